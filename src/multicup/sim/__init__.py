"""PyBullet simulation: synthetic bin scenes (bin, dropped objects, depth camera with a sensor model)."""
