# Five household items on a yellow seat: a snack box, a plastic ball, a spray bottle, a toothpaste tube and a
# clear plastic bottle. The boxes and bins at the top (other containers), the chair backrest in front and the
# floor are elsewhere. The ball lies on the box's corner (drawn after it).
frame: table_mixed_items
support:
  - {kind: support, polygon: [[321, 180], [869, 193], [877, 201], [877, 597], [780, 589], [637, 589], [494, 592],
                              [444, 599], [423, 610], [395, 628], [305, 628], [303, 400], [306, 230], [312, 190]]}
objects:
  - {name: "red snack box (Lotte)", polygon: [[441, 361], [641, 449], [589, 550], [394, 467]]}
  - {name: "green-yellow plastic ball", polygon: [[509, 261], [530, 264], [565, 283], [585, 302], [597, 323], [597, 348],
                                              [593, 371], [573, 395], [550, 407], [537, 410], [510, 409], [489, 403],
                                              [468, 391], [457, 379], [449, 343], [452, 318], [465, 295], [485, 269]]}
  - {name: "spray bottle", polygon: [[580, 227], [602, 223], [613, 270], [627, 277], [655, 367], [653, 373], [617, 380],
                                     [610, 373], [587, 290], [590, 282], [583, 250]]}
  - {name: "toothpaste tube", polygon: [[700, 222], [767, 240], [762, 247], [710, 403], [697, 440], [655, 430],
                                        [660, 403], [682, 320], [698, 247]]}
  - {name: "clear plastic bottle (lying)", polygon: [[730, 345], [790, 350], [792, 367], [783, 440], [767, 473],
                                                     [797, 477], [783, 500], [770, 520], [743, 523], [722, 510],
                                                     [727, 483], [730, 453], [723, 410], [727, 353]]}
refine:
  min_height_m: 0.004
