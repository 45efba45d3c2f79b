# `corridor`'s shape at 0.60 m wide (issue 15: narrow passages). Not a default study.
name: corridor-060
description: >-
  0.60 m wide corridor: 3 m straight, a left bend, 2 m, a right bend, 3 m to the goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.0, 1.700], [6.0, 2.300]]
walls:
  # left wall (inner side of the first bend)
  - [[-0.5, 0.300], [2.700, 0.300], [2.700, 2.300], [6.5, 2.300]]
  # right wall (inner side of the second bend)
  - [[-0.5, -0.300], [3.300, -0.300], [3.300, 1.700], [6.5, 1.700]]
  # back wall behind the start
  - [[-0.5, -0.300], [-0.5, 0.300]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [6.5, 2.0]]
