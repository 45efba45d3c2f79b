# A straight 1.2 m wide corridor with boxes in the way, alternately on each side.
# The gaps beside the boxes are 0.66 m: with ψ = 40° the front sensors of a robot centred in
# a narrower gap both read ~0.25 m, and their brake (2·β/d^(1/4) ≈ 28 N) outweighs full
# sticks (16 N), so assisted driving (a2-a4) could not pass it at all.
name: obstacles
description: >-
  1.2 m wide, 7 m long corridor with three boxes to pass, alternately on the left and right.
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[6.5, -0.6], [6.5, 0.6]]
walls:
  - [[-0.5, 0.6], [7.0, 0.6]]
  - [[-0.5, -0.6], [7.0, -0.6]]
  - [[-0.5, -0.6], [-0.5, 0.6]]
obstacles:
  - [[1.8, -0.6], [2.2, -0.6], [2.2, -0.06], [1.8, -0.06]]
  - [[3.6, 0.06], [4.0, 0.06], [4.0, 0.6], [3.6, 0.6]]
  - [[5.2, -0.6], [5.6, -0.6], [5.6, -0.06], [5.2, -0.06]]
centreline: [[0.0, 0.0], [1.3, 0.0], [2.0, 0.27], [2.8, 0.0], [3.8, -0.27], [4.6, 0.0], [5.4, 0.27], [6.2, 0.0], [7.0, 0.0]]
