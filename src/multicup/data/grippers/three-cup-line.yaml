# Three-cup vacuum gripper: a line of three cups at 40 mm pitch, the middle one at the TCP, 10 mm cup radius.
name: three-cup-line
description: three 20 mm suction cups in a line at 40 mm pitch, the middle cup at the TCP
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.040, 0.0, 0.0]
  - [0.0, 0.0, 0.0]
  - [-0.040, 0.0, 0.0]
