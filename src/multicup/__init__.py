"""multicup: grasp planning for vacuum grippers with several suction cups.

Public API::

    import multicup
    plan = multicup.plan(multicup.Observation(depth, intrinsics), affordance, multicup.load_gripper("two-cup"))
"""

from multicup.config import PlannerConfig
from multicup.errors import ConfigError, EncodingError, InputError, ModelError, MulticupError
from multicup.geometry.camera import Intrinsics
from multicup.gripper import GripperSpec, load_gripper
from multicup.planner.pipeline import plan
from multicup.types import Candidates, CheckDiagnostics, Grasp, ObjectMap, Observation, Plan, ScoreTerms, SingleCupTerms

__all__ = [
    "plan", "load_gripper", "GripperSpec", "PlannerConfig", "Observation", "Intrinsics", "Plan", "Grasp",
    "ObjectMap", "ScoreTerms", "SingleCupTerms", "CheckDiagnostics", "Candidates", "MulticupError", "InputError", "ConfigError", "EncodingError", "ModelError",
]
__version__ = "0.1.0"
