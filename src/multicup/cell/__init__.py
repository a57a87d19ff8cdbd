"""Simulated picking cell (PyBullet) for the paper's picking experiment (Sec. 6.2, Table 2).

Modules: :mod:`~multicup.cell.suction` (per-cup seal test and holding model),
:mod:`~multicup.cell.gripper_body` (floating gripper driven by a force-limited constraint),
:mod:`~multicup.cell.timing` (trapezoidal motion timing), :mod:`~multicup.cell.object_sets` (the
boxes, fruits and daily necessities), :mod:`~multicup.cell.picking` (the cell, affordance sources,
one trial), :mod:`~multicup.cell.report` (records, resume, Table 2
report). PyBullet is imported only when a cell is built. See ``docs/simulation.md``.
"""

from multicup.cell.picking import CellConfig, TrialResult, TrialSpec, run_trial
from multicup.cell.suction import SuctionConfig
from multicup.cell.timing import MotionTiming

__all__ = ["CellConfig", "TrialSpec", "TrialResult", "run_trial", "SuctionConfig", "MotionTiming"]
