# `corridor`'s shape at 0.50 m wide (issue 15: narrow passages). Not a default study.
name: corridor-050
description: >-
  0.50 m wide corridor: 3 m straight, a left bend, 2 m, a right bend, 3 m to the goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.0, 1.750], [6.0, 2.250]]
walls:
  # left wall (inner side of the first bend)
  - [[-0.5, 0.250], [2.750, 0.250], [2.750, 2.250], [6.5, 2.250]]
  # right wall (inner side of the second bend)
  - [[-0.5, -0.250], [3.250, -0.250], [3.250, 1.750], [6.5, 1.750]]
  # back wall behind the start
  - [[-0.5, -0.250], [-0.5, 0.250]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [6.5, 2.0]]
