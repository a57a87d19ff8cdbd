# Blue tote packed with nine product cartons lying flat in two layers (top layer ~0.80 m, lower ~0.86-0.88 m,
# tote floor ~0.94 m). Outlines from the colour image, checked against the depth steps.
frame: tote_packed_cartons
support:
  - {kind: container, polygon: [[293, 52], [1048, 55], [1050, 550], [290, 548]]}
  - {kind: support, polygon: [[378, 130], [955, 110], [955, 528], [382, 528]]}
objects:
  # lower layer (drawn first; the top layer covers parts of them)
  - {name: lower carton top-left (icon panel visible), polygon: [[372, 142], [664, 142], [665, 205], [372, 205]]}
  - {name: lower carton right row 2 (ring), polygon: [[667, 218], [941, 218], [941, 303], [667, 303]]}
  - {name: lower carton right row 3 (barcode), polygon: [[668, 303], [946, 303], [946, 381], [668, 381]]}
  - {name: lower carton right row 4 (ring), polygon: [[700, 381], [941, 381], [941, 470], [700, 470]]}
  - {name: lower carton bottom-left (end visible), polygon: [[381, 400], [440, 400], [440, 497], [381, 497]]}
  # top layer
  - {name: top carton left row 2 (ring), polygon: [[371, 200], [665, 200], [665, 299], [371, 299]]}
  - {name: top carton left row 3 (ring), polygon: [[372, 299], [668, 299], [668, 397], [372, 397]]}
  - {name: top carton bottom row (ring), polygon: [[426, 398], [721, 398], [721, 495], [426, 495]]}
  - {name: top carton top-right (ring), polygon: [[672, 113], [975, 117], [975, 225], [672, 222]]}
