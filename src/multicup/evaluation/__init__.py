"""Evaluation of planned grasps: pose-error metrics and the paper's Table 1."""
