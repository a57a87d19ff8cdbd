# Two-cup vacuum gripper (paper Fig. 2). The paper gives no dimensions: cups 50 mm apart
# (x = +-25 mm from the TCP), 10 mm cup radius (20 mm cups), typical of compact picking tools.
name: two-cup
description: two 20 mm suction cups, 50 mm apart, TCP midway
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.025, 0.0, 0.0]
  - [-0.025, 0.0, 0.0]
