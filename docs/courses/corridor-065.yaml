# `corridor`'s shape at 0.65 m wide (issue 15: narrow passages). Not a default study.
name: corridor-065
description: >-
  0.65 m wide corridor: 3 m straight, a left bend, 2 m, a right bend, 3 m to the goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.0, 1.675], [6.0, 2.325]]
walls:
  # left wall (inner side of the first bend)
  - [[-0.5, 0.325], [2.675, 0.325], [2.675, 2.325], [6.5, 2.325]]
  # right wall (inner side of the second bend)
  - [[-0.5, -0.325], [3.325, -0.325], [3.325, 1.675], [6.5, 1.675]]
  # back wall behind the start
  - [[-0.5, -0.325], [-0.5, 0.325]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [6.5, 2.0]]
