"""The plants: the exact ideal plant and the MuJoCo teams (the only code that imports mujoco)."""

from ..resources import ROBOT_FILE_NAMES

__all__ = ["ROBOT_FILE_NAMES", "MAX_CONTACT_TEAMS"]

# Teams one MuJoCo model may hold with robot-robot contacts: each team's robots get their own collision bit
# (bits 2..30 of a signed 32-bit mask; bit 1 is the floor's), so that packed teams never touch each other's copies.
MAX_CONTACT_TEAMS = 29
