"""Simulated picking cell (PyBullet): suction model, floating gripper, motion timing, picking trials."""
