"""multicup: grasp planning for vacuum grippers with several suction cups.

Public API (see the README for a ten-line example)::

    import multicup
    gripper = multicup.load_gripper("two-cup")
    plan = multicup.plan(observation, affordance, gripper)
"""

from multicup.errors import ConfigError, EncodingError, InputError, ModelError, MulticupError

__all__ = ["MulticupError", "InputError", "ConfigError", "EncodingError", "ModelError"]
__version__ = "0.1.0"
