# A corridor whose width changes: 0.8 m, tapering over 1 m to 0.5 m for 2 m, then opening to
# 0.7 m (issue 15: narrow passages). Not a default study.
name: narrowing
description: >-
  Straight corridor 8 m long: 0.8 m wide for 2 m, tapering to 0.5 m over 1 m, 0.5 m for
  2 m, opening to 0.7 m over 0.5 m, goal line at 7.5 m.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[7.5, -0.35], [7.5, 0.35]]
walls:
  - [[-0.5, 0.4], [2.0, 0.4], [3.0, 0.25], [5.0, 0.25], [5.5, 0.35], [8.0, 0.35]]
  - [[-0.5, -0.4], [2.0, -0.4], [3.0, -0.25], [5.0, -0.25], [5.5, -0.35], [8.0, -0.35]]
  - [[-0.5, -0.4], [-0.5, 0.4]]
centreline: [[0.0, 0.0], [8.0, 0.0]]
