# Hand-made labels of the real frames in ../shared/data/graspnet_example (validation data).
frames:
  - name: graspnet_example
    depth: depth.png
    depth_scale: 0.001
    intrinsics: meta.mat
    color: color.png
