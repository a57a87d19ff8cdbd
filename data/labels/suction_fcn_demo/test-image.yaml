# Suction FCN demo: cluttered red tote with ARC 2017 items (640x480, SR300). Outlines from the colour image,
# checked against the objects' depth over the empty tote (test-background.depth.png). Several items are
# transparent (bottle, bag) or thin and tangled (measuring spoons): their outlines are the loosest here.
# No depth refinement: the tote floor is almost all covered, so a floor plane could not be fitted reliably.
frame: test-image
support:
  - {kind: container, polygon: [[160, 0], [500, 0], [595, 479], [40, 479]]}
  - {kind: support, polygon: [[190, 150], [460, 150], [472, 479], [165, 479]]}
objects:
  - {name: "gum pack (behind, top)", polygon: [[247, 120], [300, 116], [307, 157], [253, 160]]}
  - {name: "clear package (under the toothbrush packs, around the tape roll; uncertain)",
     polygon: [[343, 190], [362, 185], [395, 215], [407, 258], [433, 250], [440, 300], [330, 304], [340, 285]]}
  - {name: "white socks pack (FreshIQ header)", polygon: [[253, 157], [327, 160], [340, 177], [343, 230], [340, 280],
                                                         [283, 287], [193, 290], [190, 250], [197, 223], [250, 217],
                                                         [260, 173]]}
  - {name: "Reynolds wrap box (blue, right)", polygon: [[417, 104], [454, 104], [476, 296], [436, 302], [430, 290]]}
  - {name: "Oral-B toothbrush pack (blue, tilted)", polygon: [[300, 132], [353, 104], [400, 160], [345, 192]]}
  - {name: "Colgate toothbrush 4-pack (red)", polygon: [[355, 175], [393, 150], [467, 218], [407, 258]]}
  - {name: "black mesh pencil cup (lying)", polygon: [[190, 110], [233, 108], [250, 127], [258, 173], [258, 220],
                                                    [247, 237], [217, 243], [195, 237], [160, 213], [153, 190],
                                                    [163, 157], [177, 123]]}
  - {name: "blue flashlight", polygon: [[347, 203], [363, 205], [362, 277], [347, 282], [343, 267]]}
  - {name: "white tape roll", polygon: [[370, 253], [383, 247], [407, 250], [417, 267], [410, 287], [390, 290],
                                        [373, 280]]}
  - {name: "white-green stick box (left)", polygon: [[190, 285], [297, 283], [300, 318], [192, 327]]}
  - {name: "black fleece item", polygon: [[322, 292], [380, 290], [433, 292], [475, 318], [478, 380],
                                          [460, 392], [433, 400], [395, 390], [347, 385], [317, 392], [290, 380],
                                          [262, 372], [250, 350], [255, 330], [300, 318]]}
  - {name: "dark box with yellow print (behind the stick box)", polygon: [[297, 283], [322, 283], [324, 305], [300, 310]]}
  - {name: "Irish Spring soap box (green)", polygon: [[180, 352], [240, 348], [245, 395], [228, 448], [173, 450],
                                                    [172, 400]]}
  - {name: "yellow box (bottom edge)", polygon: [[227, 453], [277, 450], [300, 460], [303, 479], [217, 479]]}
  - {name: "red-white package (bottom edge)", polygon: [[303, 462], [347, 460], [393, 467], [400, 479], [303, 479]]}
  - {name: "metal measuring spoons", polygon: [[220, 413], [243, 390], [260, 383], [253, 357], [270, 358], [317, 390],
                                               [320, 420], [310, 460], [287, 460], [257, 450], [227, 450],
                                               [220, 430]]}
  - {name: "clear plastic bottle (lying)", polygon: [[320, 390], [347, 380], [393, 387], [443, 403], [450, 420],
                                                     [443, 453], [393, 473], [347, 470], [327, 447], [317, 420]]}
  - {name: "clear plastic bag (right)", polygon: [[450, 390], [473, 387], [493, 393], [490, 440], [467, 477],
                                                  [443, 480], [447, 447]]}
