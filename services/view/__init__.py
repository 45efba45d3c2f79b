"""`mrc view`: the live system to the Foxglove app, on the channels a recording has."""
