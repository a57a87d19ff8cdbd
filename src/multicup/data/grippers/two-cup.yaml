# Two-cup vacuum gripper (paper Fig. 2). The paper gives no dimensions: cups 50 mm apart
# (x = +-25 mm from the TCP), 10 mm cup radius (20 mm cups), typical of compact picking tools.
name: two-cup
description: two 20 mm suction cups, 50 mm apart, TCP midway
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.025, 0.0, 0.0]
  - [-0.025, 0.0, 0.0]
# the body in the simulated picking cell (metres, kilograms): cups, a plate over them, a wrist above
body:
  cup_length_m: 0.02
  plate_thickness_m: 0.01
  plate_margin_m: 0.012
  wrist_radius_m: 0.035
  wrist_length_m: 0.12
  mass_kg: 1.0
