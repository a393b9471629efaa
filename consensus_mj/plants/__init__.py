"""The plants: the exact ideal plant and the MuJoCo teams (the only code that imports mujoco)."""

from ..resources import ROBOT_FILE_NAMES

__all__ = ["ROBOT_FILE_NAMES"]
