"""The multi-cup grasp planner (paper Algorithms 1-5)."""
