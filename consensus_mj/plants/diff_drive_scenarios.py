"""Stopgap: differential-drive scenarios before the scenario schema knows them.

``plant.robot = "diff_drive"`` and the keys ``plant.handle_offset``,
``plant.wheel_kv`` and ``plant.friction`` are read by
:class:`~consensus_mj.plants.mujoco.DiffDrivePlant` with ``getattr``; until
the scenario loader (``consensus_mj/spec``) accepts them, tests, benchmarks
and sweeps build such scenarios here: :func:`diff_drive_scenario` puts a
:class:`DiffDrivePlantConfig` into any scenario, :func:`load_diff_drive_scenario`
reads ``scenarios/diffdrive-*.toml`` by letting the loader validate everything
but those keys. Delete this module once the spec accepts them.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

from ..resources import bundled_scenario
from ..spec.scenario import PlantConfig, Scenario, parse_scenario
from .mujoco import DIFF_DRIVE, DIFF_DRIVE_DEFAULTS

__all__ = ["DiffDrivePlantConfig", "diff_drive_scenario", "load_diff_drive_scenario"]

_NEW_KEYS = tuple(DIFF_DRIVE_DEFAULTS)


@dataclasses.dataclass(frozen=True)
class DiffDrivePlantConfig(PlantConfig):
    """:class:`PlantConfig` plus the differential-drive keys (see DiffDrivePlant)."""

    handle_offset: float = DIFF_DRIVE_DEFAULTS["handle_offset"]
    wheel_kv: float = DIFF_DRIVE_DEFAULTS["wheel_kv"]
    friction: float = DIFF_DRIVE_DEFAULTS["friction"]


def diff_drive_scenario(scenario: Scenario, **params) -> Scenario:
    """``scenario`` on MuJoCo differential-drive robots; ``params``: handle_offset, wheel_kv, friction, or any PlantConfig field."""
    fields = {f.name: getattr(scenario.plant, f.name) for f in dataclasses.fields(PlantConfig)}
    fields.update(kind="mujoco", robot=DIFF_DRIVE)
    fields.update({k: getattr(scenario.plant, k) for k in _NEW_KEYS if hasattr(scenario.plant, k)})
    fields.update(params)
    return dataclasses.replace(scenario, plant=DiffDrivePlantConfig(**fields))


def load_diff_drive_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file whose ``[plant]`` table may have ``robot = "diff_drive"`` and the new keys."""
    path = Path(path_or_name)
    if not path.exists():
        path = bundled_scenario(str(path_or_name)) or path
    raw = path.read_bytes()
    text = raw.decode("utf-8")
    plant = tomllib.loads(text).get("plant", {})
    if plant.get("robot") != DIFF_DRIVE:
        return parse_scenario(text, source=path.name, default_name=path.stem, base_dir=path.parent)
    # Drop the lines the loader does not know yet, then put the keys back.
    lines = [line for line in text.splitlines()
             if not re.match(rf"\s*({'|'.join(_NEW_KEYS)})\s*=", line) and not re.match(r'\s*robot\s*=\s*"diff_drive"', line)]
    scenario = parse_scenario("\n".join(lines) + "\n", source=path.name, default_name=path.stem, base_dir=path.parent)
    scenario = dataclasses.replace(scenario, source_bytes=raw)
    return diff_drive_scenario(scenario, **{k: plant[k] for k in _NEW_KEYS if k in plant})
