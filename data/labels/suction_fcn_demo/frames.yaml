# Hand-made labels of the real frames in ../shared/data/suction_fcn_demo (validation data).
frames:
  - name: test-image
    depth: test-image.depth.png
    depth_scale: 0.0001     # deci-millimetres
    intrinsics: test-camera-intrinsics.txt
    color: test-image.color.png
