# Shallow orange tray (rim ~0.545 m, floor ~0.615 m; a white sheet lies on the floor) with three flanged metal
# bushings (tops ~0.55 m). The aluminium table around the tray, the cables and the box at the bottom left are
# elsewhere.
frame: tray_metal_parts
support:
  - {kind: container, polygon: [[270, 120], [985, 120], [1005, 140], [1005, 562], [985, 582], [270, 580], [250, 560],
                                [250, 140]]}
  - {kind: support, polygon: [[335, 170], [946, 167], [946, 541], [335, 541]]}
objects:
  - {name: "metal bushing left", polygon: [[406, 317], [412, 323], [426, 320], [429, 333], [441, 353], [464, 360],
                                          [486, 363], [509, 353], [519, 333], [515, 311], [501, 287], [504, 271],
                                          [495, 263], [481, 261], [452, 273], [424, 290], [408, 307]]}
  - {name: "metal bushing middle", polygon: [[564, 329], [572, 328], [612, 361], [644, 390], [641, 403], [632, 399],
                                            [615, 390], [612, 404], [601, 424], [572, 431], [546, 421], [535, 396],
                                            [541, 373], [558, 361], [566, 344], [561, 333]]}
  - {name: "metal bushing right", polygon: [[705, 279], [715, 276], [727, 279], [760, 303], [777, 323], [785, 340],
                                           [782, 355], [772, 356], [760, 343], [757, 345], [752, 365], [735, 378],
                                           [710, 379], [687, 367], [682, 345], [687, 322], [702, 307], [712, 300],
                                           [705, 287]]}
refine:
  min_height_m: 0.004
