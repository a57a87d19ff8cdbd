# Four-cup vacuum gripper: a 2x2 square of 50 mm pitch around the TCP, 10 mm cup radius.
name: four-cup
description: four 20 mm suction cups on a 50 mm square, TCP at its centre
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.025, 0.025, 0.0]
  - [-0.025, 0.025, 0.0]
  - [-0.025, -0.025, 0.0]
  - [0.025, -0.025, 0.0]
