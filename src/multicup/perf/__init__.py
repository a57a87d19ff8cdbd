"""Timing across checkouts: the A/B benchmark of ``multicup bench --against`` (:mod:`multicup.perf.ab`) on the
real frames and the bench's synthetic bins (:mod:`multicup.perf.workloads`)."""
