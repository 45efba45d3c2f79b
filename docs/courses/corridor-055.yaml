# `corridor`'s shape at 0.55 m wide (issue 15: narrow passages). Not a default study.
name: corridor-055
description: >-
  0.55 m wide corridor: 3 m straight, a left bend, 2 m, a right bend, 3 m to the goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.0, 1.725], [6.0, 2.275]]
walls:
  # left wall (inner side of the first bend)
  - [[-0.5, 0.275], [2.725, 0.275], [2.725, 2.275], [6.5, 2.275]]
  # right wall (inner side of the second bend)
  - [[-0.5, -0.275], [3.275, -0.275], [3.275, 1.725], [6.5, 1.725]]
  # back wall behind the start
  - [[-0.5, -0.275], [-0.5, 0.275]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [6.5, 2.0]]
