# A 0.45 m doorway in a wall across a 1.2 m room (issue 15: narrow passages). The outline
# (body and tyres) is 0.40 m wide, so the doorway leaves 2.4 cm a side. Not a default study.
name: doorway-045
description: >-
  1.2 m wide room, 6 m long, crossed at 3 m by a 10 cm thick wall with a 0.45 m doorway
  on the centreline; goal line at 5.5 m.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[5.5, -0.6], [5.5, 0.6]]
walls:
  - [[-0.5, 0.6], [6.0, 0.6]]
  - [[-0.5, -0.6], [6.0, -0.6]]
  - [[-0.5, -0.6], [-0.5, 0.6]]
obstacles:
  # the wall across the room, either side of the doorway
  - [[3.0, 0.225], [3.1, 0.225], [3.1, 0.6], [3.0, 0.6]]
  - [[3.0, -0.6], [3.1, -0.6], [3.1, -0.225], [3.0, -0.225]]
centreline: [[0.0, 0.0], [6.0, 0.0]]
