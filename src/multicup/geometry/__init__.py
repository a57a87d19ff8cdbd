"""Geometry: camera model, rigid transforms, rotations, normals and voxel grids."""
