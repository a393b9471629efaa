"""Where the bundled scenarios and MJCF models are read from.

They live at the top of the repository (``scenarios/``, ``models/``) and are
installed inside the package as ``consensus_mj/scenarios`` and
``consensus_mj/models`` (see ``pyproject.toml``), so a wheel and an editable
checkout find them the same way: through the import system (:mod:`importlib`).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

__all__ = ["scenarios_dir", "models_dir", "bundled_scenario", "bundled_scenario_names", "ROBOT_FILE_NAMES", "robot_file"]

# The MJCF file of each bundled robot (``plant.robot``), in models/.
ROBOT_FILE_NAMES = {"point_mass": "point_mass_robot.xml", "planar": "planar_robot.xml", "diff_drive": "diff_drive_robot.xml"}


def _data_dir(name: str) -> Path:
    # Data-only packages without __init__.py (namespace packages): their
    # directory is the spec's search location, in a wheel and in an editable
    # install alike (importlib.resources.files gives a MultiplexedPath for them).
    spec = importlib.util.find_spec(f"consensus_mj.{name}")
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(__file__).resolve().parent.parent / name  # a source tree used without installing it


def scenarios_dir() -> Path:
    """Directory of the bundled ``<name>.toml`` scenario files."""
    return _data_dir("scenarios")


def models_dir() -> Path:
    """Directory of the bundled MJCF models."""
    return _data_dir("models")


def bundled_scenario_names() -> list[str]:
    """Stems of the bundled scenario files, sorted."""
    return sorted(path.stem for path in scenarios_dir().glob("*.toml"))


def bundled_scenario(name: str) -> Path | None:
    """Path of the bundled ``<name>.toml`` if it exists."""
    if name not in bundled_scenario_names():
        return None
    return scenarios_dir() / f"{name}.toml"


def robot_file(robot: str) -> Path:
    """The MJCF file of ``plant.robot``: a bundled robot's in models/, else the (settled, absolute) path itself."""
    name = ROBOT_FILE_NAMES.get(robot)
    return models_dir() / name if name is not None else Path(robot)
