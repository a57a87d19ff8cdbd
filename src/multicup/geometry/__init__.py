"""Geometry: camera model, rigid transforms, rotations, normals and tangent bases, pixel-neighbour edges, voxel grids."""
