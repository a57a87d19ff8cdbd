"""The picking benchmark (paper Sec. 6.2, Table 2), built on the PyBullet world of :mod:`multicup.sim`.

Modules: :mod:`~multicup.cell.config` (:class:`CellConfig`), :mod:`~multicup.cell.picking` (the cell in
a live client and one attempt), :mod:`~multicup.cell.policy` (affordance sources, planning, which grasp
to try, retries), :mod:`~multicup.cell.variants` (yaw / tilt variants of a single-cup grasp),
:mod:`~multicup.cell.oracle` (the simulator-side affordance), :mod:`~multicup.cell.trial` (one trial),
:mod:`~multicup.cell.runner` (jobs, process pool, Ray, resume), :mod:`~multicup.cell.run_folder` (the
run folder and resuming; the Table 2 report is :mod:`multicup.evaluation.table2`), :mod:`~multicup.cell.frames` (overview pictures), :mod:`~multicup.cell.timing`
(trapezoidal motion timing), :mod:`~multicup.cell.suction` (seal test), :mod:`~multicup.cell.hold`
(holding and letting go), :mod:`~multicup.cell.gripper_body` (the floating gripper). PyBullet is
imported only when a cell is built. See ``docs/simulation.md``.
"""

from multicup.cell.config import CellConfig
from multicup.cell.runner import RunSummary, run_benchmark
from multicup.cell.suction import SuctionConfig
from multicup.cell.timing import MotionTiming
from multicup.cell.trial import TrialResult, TrialSpec, run_trial

__all__ = ["CellConfig", "TrialSpec", "TrialResult", "run_trial", "run_benchmark", "RunSummary", "SuctionConfig",
           "MotionTiming"]
