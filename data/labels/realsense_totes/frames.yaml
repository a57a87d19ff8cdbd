# Hand-made labels of the real frames in ../shared/data/realsense_totes (validation data).
frames:
  - name: tote_packed_cartons
    depth: tote_packed_cartons.depth.png
    depth_scale: 0.001
    max_depth_m: 5.0        # readings beyond are missing (RealSense 65535)
    intrinsics: intrinsics.json
    color: tote_packed_cartons.color.png
  - name: tote_one_carton
    depth: tote_one_carton.depth.png
    depth_scale: 0.001
    max_depth_m: 5.0        # readings beyond are missing (RealSense 65535)
    intrinsics: intrinsics.json
    color: tote_one_carton.color.png
  - name: table_flat_boxes
    depth: table_flat_boxes.depth.png
    depth_scale: 0.001
    max_depth_m: 5.0        # readings beyond are missing (RealSense 65535)
    intrinsics: intrinsics.json
    color: table_flat_boxes.color.png
  - name: table_mixed_items
    depth: table_mixed_items.depth.png
    depth_scale: 0.001
    max_depth_m: 5.0        # readings beyond are missing (RealSense 65535)
    intrinsics: intrinsics.json
    color: table_mixed_items.color.png
  - name: tray_metal_parts
    depth: tray_metal_parts.depth.png
    depth_scale: 0.001
    max_depth_m: 5.0        # readings beyond are missing (RealSense 65535)
    intrinsics: intrinsics.json
    color: tray_metal_parts.color.png
