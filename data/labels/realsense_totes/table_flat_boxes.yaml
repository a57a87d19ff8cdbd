# Five flat boxes on a yellow seat (seen from above). The seat top is the support; the wooden floor, the chair
# backrest in front and the green chair on the left are elsewhere. Lower boxes first (from the depth).
frame: table_flat_boxes
support:
  - {kind: support, polygon: [[392, 163], [953, 163], [958, 170], [958, 594], [940, 587], [890, 573], [770, 566],
                              [637, 565], [503, 568], [410, 577], [389, 592], [388, 170]]}
objects:
  - {name: Staples box (right), polygon: [[758, 266], [903, 267], [902, 460], [760, 462]]}
  - {name: red Lotte box (centre), polygon: [[542, 300], [755, 297], [756, 420], [543, 421]]}
  - {name: crepe box (top), polygon: [[505, 193], [757, 193], [759, 300], [506, 302]]}
  - {name: 2080 toothpaste box (bottom), polygon: [[513, 428], [757, 420], [758, 493], [516, 503]]}
  - {name: "Dewbell small box (left, tilted)", polygon: [[403, 323], [500, 292], [540, 398], [440, 428]]}
refine:
  min_height_m: 0.004
