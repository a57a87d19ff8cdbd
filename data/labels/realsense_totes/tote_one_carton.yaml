# Blue tote holding one product carton (top ~0.875 m, tote floor ~0.945 m). The neighbouring totes'
# upright cartons (right edge, bottom) are other containers: not labelled.
frame: tote_one_carton
support:
  - {kind: container, polygon: [[305, 52], [1052, 58], [1058, 552], [303, 548]]}
  - {kind: support, polygon: [[398, 163], [948, 163], [948, 527], [398, 527]]}
objects:
  - {name: product carton (ring), polygon: [[460, 148], [730, 149], [731, 245], [460, 246]]}
refine:
  min_height_m: 0.004
