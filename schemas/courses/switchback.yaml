# A course the synthetic operators were not calibrated on: bends the other way from
# `corridor` (right, then left), 0.8 m wide, with a box standing 12 cm out from the wall
# in the middle leg (the gap beside it is 0.68 m, as wide as `corridor`).
name: switchback
description: >-
  0.8 m wide: 3 m straight, a right bend, 2 m down past a box, a left bend, 3.5 m to the
  goal line.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.5, -2.4], [6.5, -1.6]]
walls:
  # outer wall of the first bend (inner side of the second)
  - [[-0.5, 0.4], [3.4, 0.4], [3.4, -1.6], [7.0, -1.6]]
  # inner wall of the first bend (outer side of the second)
  - [[-0.5, -0.4], [2.6, -0.4], [2.6, -2.4], [7.0, -2.4]]
  # back wall behind the start
  - [[-0.5, -0.4], [-0.5, 0.4]]
obstacles:
  - [[3.28, -1.0], [3.4, -1.0], [3.4, -1.3], [3.28, -1.3]]
centreline: [[0.0, 0.0], [3.0, 0.0], [3.0, -2.0], [7.0, -2.0]]
