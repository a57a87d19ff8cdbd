# Nine-cup vacuum gripper: a 3x3 grid at 35 mm pitch, the centre cup at the TCP, 10 mm cup radius.
name: nine-cup-grid
description: nine 20 mm suction cups on a 3x3 grid of 35 mm pitch, the centre cup at the TCP
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.035, 0.035, 0.0]
  - [0.0, 0.035, 0.0]
  - [-0.035, 0.035, 0.0]
  - [0.035, 0.0, 0.0]
  - [0.0, 0.0, 0.0]
  - [-0.035, 0.0, 0.0]
  - [0.035, -0.035, 0.0]
  - [0.0, -0.035, 0.0]
  - [-0.035, -0.035, 0.0]
