# Two-cup vacuum gripper for fruit-sized objects: cups 70 mm apart (x = +-35 mm from the TCP), the
# diameter of a typical fruit of the picking cell's fruit set (50-85 mm, docs/simulation.md), so that
# two touching fruits of that size can be held each at its top; 10 mm cup radius as the two-cup preset.
name: two-cup-wide
description: two 20 mm suction cups, 70 mm apart, TCP midway
cup_radius_m: 0.010
vacuum_pressure_pa: 60000.0
cups_m:
  - [0.035, 0.0, 0.0]
  - [-0.035, 0.0, 0.0]
# the body in the simulated picking cell (metres, kilograms): cups, a plate over them, a wrist above
body:
  cup_length_m: 0.02
  plate_thickness_m: 0.01
  plate_margin_m: 0.012
  wrist_radius_m: 0.035
  wrist_length_m: 0.12
  mass_kg: 1.0
