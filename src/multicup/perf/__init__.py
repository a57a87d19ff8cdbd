"""Timing: the benchmarks of ``multicup bench`` (:mod:`multicup.perf.benchmarks`: resolutions, cold start,
the service's overhead; :mod:`multicup.perf.stages`: where a plan's time goes), and the A/B benchmark of
``multicup bench --against`` (:mod:`multicup.perf.ab`) on the real frames and the bench's synthetic bins
(:mod:`multicup.perf.workloads`)."""
