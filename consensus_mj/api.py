"""Python API: ``load_scenario``, ``prepare``, ``execute`` and ``simulate`` (all from the one pipeline)."""

from __future__ import annotations

from .sim.pipeline import Prepared, apply_overrides, compare, execute, make_plant, prepare, simulate
from .sim.results import CompareMetrics, RunMetrics, RunResult
from .spec.scenario import Scenario, ScenarioError, load_scenario

__all__ = [
    "load_scenario",
    "prepare",
    "execute",
    "simulate",
    "compare",
    "make_plant",
    "apply_overrides",
    "Prepared",
    "RunResult",
    "RunMetrics",
    "CompareMetrics",
    "Scenario",
    "ScenarioError",
]
