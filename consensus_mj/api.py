"""Python API: ``load_scenario`` and ``simulate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .plants.ideal import IdealPlant
from .sim.loop import RunResult, run_loop
from .sim.proof import gate, prove
from .spec.scenario import PLANT_KINDS, Scenario, ScenarioError, load_scenario
from .spec.setup import Setup

__all__ = ["load_scenario", "simulate", "make_plant", "apply_overrides"]


def make_plant(setup: Setup, kind: str, *, run_dir: Path | None = None):
    """Build the plant ``kind`` ("ideal" or "mujoco") for a realized scenario."""
    s = setup.scenario
    if kind == "ideal":
        return IdealPlant(s.exosystem, s.control_period)
    if kind == "mujoco":
        from .plants.mujoco import MujocoPlant  # the only module that imports mujoco

        return MujocoPlant(setup)
    raise ValueError(f"plant must be one of {', '.join(PLANT_KINDS)}, got {kind!r}")


def apply_overrides(scenario: Scenario, **overrides: Any) -> Scenario:
    """Apply ``seed``, ``duration`` and ``dobc`` overrides (None leaves a field)."""
    unknown = set(overrides) - {"seed", "duration", "dobc"}
    if unknown:
        raise TypeError(f"unknown override(s) {sorted(unknown)}; expected seed, duration, dobc")
    changes: dict[str, Any] = {}
    if overrides.get("seed") is not None:
        seed = overrides["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"--seed: expected an integer >= 0, got {seed!r}")
        changes["seed"] = seed
    if overrides.get("duration") is not None:
        duration = float(overrides["duration"])
        if not duration > 0 or duration != duration or duration == float("inf"):
            raise ScenarioError(f"--duration: expected a finite number > 0, got {overrides['duration']!r}")
        changes["duration"] = duration
    if overrides.get("dobc") is False:
        changes["observer"] = False
    return scenario.replace(**changes) if changes else scenario


def simulate(
    scenario: Scenario | str | Path,
    plant: str | None = None,
    *,
    allow_unproven: bool = False,
    **overrides: Any,
) -> RunResult:
    """Run a scenario and return its arrays and metrics.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario, a path, or a bundled scenario's name.
    plant : {"ideal", "mujoco"} or None
        None uses the scenario's ``plant.kind``.
    allow_unproven : bool
        Run gains outside the proven region (Theorem 4, Lemma 7).
    **overrides
        ``seed`` (int), ``duration`` (s), ``dobc`` (bool).

    Returns
    -------
    RunResult
        ``t (T,)``, ``x, v, u, d, d_hat (T, n, A)``, ``x_ref (T, A)``,
        ``mode (T,)``, ``status`` and ``metrics``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = apply_overrides(scenario, **overrides)
    setup = scenario.realize()
    gate(prove(setup), allow_unproven=allow_unproven)
    kind = plant or scenario.plant.kind
    return run_loop(setup, make_plant(setup, kind), dobc=scenario.observer)
