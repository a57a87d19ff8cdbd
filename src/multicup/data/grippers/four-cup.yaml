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
# the body in the simulated picking cell (metres, kilograms): cups, a plate over them, a wrist above
body:
  cup_length_m: 0.02
  plate_thickness_m: 0.01
  plate_margin_m: 0.012
  wrist_radius_m: 0.035
  wrist_length_m: 0.12
  mass_kg: 1.0
