"""The operator console: a web page that shows the robot live and reads a person's sticks.

Pure parts (who drives, what the page is sent) in `seat` and `view`; the web server in
`server`; the service that ties them to the bus, and publishes `stick`, in `node`.
"""
