# A corridor with turns like the paper's Fig. 6: 0.7 m wide, two bends, goal line at the end.
name: corridor
description: >-
  0.7 m wide corridor: 3 m straight, a left bend, 2 m, a right bend, 3 m to the goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.0, 1.65], [6.0, 2.35]]
walls:
  # left wall (inner side of the first bend)
  - [[-0.5, 0.35], [2.65, 0.35], [2.65, 2.35], [6.5, 2.35]]
  # right wall (inner side of the second bend)
  - [[-0.5, -0.35], [3.35, -0.35], [3.35, 1.65], [6.5, 1.65]]
  # back wall behind the start
  - [[-0.5, -0.35], [-0.5, 0.35]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [6.5, 2.0]]
