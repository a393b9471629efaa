"""The scorecard's plan: every law against every named disturbance, on the same seeds.

A *variant* is a named set of key paths and values set on the scenario
(validated like a file). Four are derived from the scenario itself
(:func:`derived_variants`, docs/robustness.md):

* ``exosystem``: the scenario as it is (the wind the observer was built for);
* ``mismatch``: the observer's model ``observer.W`` with every frequency 20 %
  high (``1.2 W``; ``K`` is placed again when the file gives ``poles``);
* ``turbulence``: the exosystem's wind replaced by frozen Dryden turbulence
  of intensity equal to the exosystem's rms (over the evaluation window),
  correlation length the initial spread of the team, advected along the
  first axis so that its correlation time is ``1 / omega`` (``omega`` the
  exosystem's fastest frequency);
* ``gust``: the exosystem's wind plus two 1-cosine gusts of twice its peak,
  each one exosystem period long, along the diagonal of the axes, in the
  evaluation window (at 1/4 and 3/5 of it).

``[scorecard.variants.NAME]`` tables add variants or replace derived ones.
:class:`ScorecardPlan` is a :class:`~consensus_mj.spec.points.SweepPlan`
whose points are ``cells x seeds`` (a cell: a law and a variant), so the
sweep machinery (packing, workers, Dask, ``--resume``) runs it unchanged;
its two columns are ``law`` and ``disturbance``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.enums import LawKind, PlantKind
from .points import SweepPlan, SweepPoint, SweptKey, parse_seeds
from .scenario import ScenarioError
from .schema import Scenario, UniformTable, one_line

__all__ = ["DERIVED", "MISMATCH", "derived_variants", "variants_of", "ScorecardPlan", "scorecard_plan", "exosystem_rms"]

DERIVED = ("exosystem", "mismatch", "turbulence", "gust")
MAX_SCORECARD_RUNS = 100_000  # cells x seeds: each cell is gated before anything runs
MISMATCH = 1.2  # the observer's frequencies in the "mismatch" variant, relative to the true ones


def exosystem_rms(scenario: Scenario) -> tuple[float, float]:
    """``(rms, peak)`` of the exosystem's ``d`` over the evaluation window, over agents and axes [m/s]."""
    from ..model.exosystem import expm_and_integral  # scipy, lazily

    d, h = scenario.disturbance, 0.01
    assert d.C is not None and isinstance(d.xi0, np.ndarray) and scenario.transient is not None
    if not d.enabled:
        return 0.0, 0.0
    t0, t1 = float(scenario.transient), float(scenario.duration)
    steps = max(1, int(math.ceil((t1 - t0) / h)))
    step, _ = expm_and_integral(d.W * ((t1 - t0) / steps), 1.0)
    xi = np.asarray(d.xi0).reshape(-1, d.W.shape[0]) @ expm_and_integral(d.W * t0, 1.0)[0].T
    values = []
    for _ in range(steps + 1):
        values.append(xi @ d.C)
        xi = xi @ step.T
    a = np.asarray(values)
    return float(np.sqrt(np.mean(a * a))), float(np.max(np.abs(a)))


def _fastest_frequency(W: np.ndarray) -> float:
    omega = float(np.max(np.abs(np.linalg.eigvals(W).imag))) if W.size else 0.0
    return omega if omega > 0 else 1.0


def _spread(scenario: Scenario) -> float:
    """The size of the team's initial spread [m] (at least 0.1 m)."""
    p = scenario.initial.positions
    if isinstance(p, UniformTable):
        size = p.high - p.low
    else:
        size = float(np.max(np.ptp(np.asarray(p), axis=0))) if np.size(p) else 0.0
    return max(size, 0.1)


def derived_variants(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The four derived variants of ``scenario`` (module docstring), as key paths and TOML-like values."""
    d, o = scenario.disturbance, scenario.observer
    assert o.W is not None and scenario.transient is not None
    rms, peak = exosystem_rms(scenario)
    omega = _fastest_frequency(d.W)
    length = _spread(scenario)
    A, m = scenario.n_axes, d.W.shape[0]
    extra = [c.model_dump(mode="json") for c in d.extra]
    window0, window = float(scenario.transient), float(scenario.duration - scenario.transient)
    period = 2.0 * math.pi / omega
    times = [round(window0 + f * window, 6) for f in (0.25, 0.6)]
    first_axis = [1.0] + [0.0] * (A - 1)
    turbulence = {"kind": "turbulence", "intensity": rms if rms > 0 else 0.1, "length_scale": length,
                  "mean_speed": length * omega, "direction": first_axis}
    gust = {"kind": "gust", "amplitude": 2.0 * (peak if peak > 0 else 0.1), "duration": period, "times": times,
            "direction": [1.0] * A}
    return {
        "exosystem": {},
        "mismatch": {"observer.W": (MISMATCH * np.asarray(o.W)).tolist()},
        "turbulence": {"disturbance.xi0": [0.0] * m, "disturbance.extra": extra + [turbulence]},
        "gust": {"disturbance.extra": extra + [gust]},
    }


def variants_of(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Every variant of the scenario: the derived ones, then the ``[scorecard.variants]`` (which replace same-named ones)."""
    return {**derived_variants(scenario), **scenario.scorecard.variants}


@dataclass(frozen=True)
class ScorecardPlan(SweepPlan):
    """A sweep plan over ``cells x seeds`` (module docstring).

    Attributes
    ----------
    cells : tuple of (LawKind, str)
        Law and variant name of each cell, in table order.
    variants : dict
        Variant name -> key paths and values.
    """

    cells: tuple[tuple[LawKind, str], ...] = ()
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.cells) * len(self.seeds)

    def iter_points(self) -> Iterator[SweepPoint]:
        """The cells in table order, each with every seed (only the cells, not the product of laws and variants)."""
        laws, names = self.swept[0].values, self.swept[1].values
        first = 0
        for law, name in self.cells:
            picks = (laws.index(law.value), names.index(name))
            for j, seed in enumerate(self.seeds):
                yield SweepPoint(first + j, (law.value, name), seed, picks)
            first += len(self.seeds)

    def values_of(self, point: SweepPoint) -> dict[str, Any]:
        law, name = point.values
        values: dict[str, Any] = {"controller.law": law, **self.variants[name], "seed": int(point.seed)}
        if self.plant is not None:
            values["plant.kind"] = self.plant.value
        return values

    def labels_of(self, point: SweepPoint) -> dict[str, str]:
        law, name = point.values
        labels = {key: f"scorecard disturbance {name!r}: {key}" for key in self.variants[name]}
        labels.update({"seed": f"--seeds {point.seed}", "controller.law": f"--laws {law}"})
        if self.plant is not None:
            labels["plant.kind"] = f"--plant {self.plant.value}"
        return labels

    def describe(self) -> dict[str, Any]:
        base = super().describe()
        base["cells"] = [f"{law.value}/{name}" for law, name in self.cells]
        return base

    def with_cells(self, cells: Sequence[tuple[LawKind, str]]) -> "ScorecardPlan":
        """The same plan over some of its cells (those the gate lets run)."""
        return ScorecardPlan(self.seeds, self.swept, self.plant, self.origin, self.seeds_text, tuple(cells), self.variants)


def _laws(text: str | None, scenario: Scenario) -> tuple[LawKind, ...]:
    if text is None:
        return tuple(scenario.scorecard.laws)
    out = []
    for part in (p.strip() for p in text.split(",")):
        try:
            out.append(LawKind(part))
        except ValueError:
            choices = ", ".join(k.value for k in LawKind)
            raise ScenarioError(one_line(f"--laws: expected laws among {choices}, got {part!r}")) from None
    if not out or len(set(out)) != len(out):
        raise ScenarioError(one_line(f"--laws: expected distinct laws, got {text!r}"))
    return tuple(out)


def _names(text: str | None, scenario: Scenario, known: dict[str, dict[str, Any]]) -> tuple[str, ...]:
    chosen = [p.strip() for p in text.split(",")] if text is not None else list(scenario.scorecard.disturbances or known)
    flag = "--disturbances" if text is not None else f"{scenario.source}: scorecard.disturbances"
    for name in chosen:
        if name not in known:
            raise ScenarioError(one_line(f"{flag}: no disturbance named {name!r} (known: {', '.join(known)})"))
    if not chosen or len(set(chosen)) != len(chosen):
        raise ScenarioError(one_line(f"{flag}: expected distinct names, got {chosen}"))
    return tuple(chosen)


def scorecard_plan(scenario: Scenario, *, laws: str | None = None, disturbances: str | None = None,
                   seeds: str | None = None, plant: str | None = None) -> ScorecardPlan:
    """The plan of ``consensus-mj scorecard`` (``--laws``, ``--disturbances``, ``--seeds``, ``--plant``; None: the scenario's).

    Raises
    ------
    ScenarioError
        An unknown law or disturbance name, a bad seed list or plant (one line).
    """
    known = variants_of(scenario)
    law_list, names = _laws(laws, scenario), _names(disturbances, scenario, known)
    seeds_text = seeds if seeds is not None else scenario.scorecard.seeds
    seed_list = parse_seeds(seeds_text, flag="--seeds" if seeds is not None else f"{scenario.source}: scorecard.seeds")
    kind = None
    if plant is not None:
        try:
            kind = PlantKind(plant)
        except ValueError:
            raise ScenarioError(one_line(f"--plant: expected one of {', '.join(k.value for k in PlantKind)}, got {plant!r}")) from None
    cells = tuple((law, name) for law in law_list for name in names)
    if len(cells) * len(seed_list) > MAX_SCORECARD_RUNS:
        flag = "--seeds" if seeds is not None else f"{scenario.source}: scorecard.seeds"
        raise ScenarioError(one_line(f"{flag}: {len(cells)} cells x {len(seed_list)} seeds is "
                                     f"{len(cells) * len(seed_list)} runs, at most {MAX_SCORECARD_RUNS} (use sweep)"))
    swept = (SweptKey.of_values("law", [law.value for law in law_list]), SweptKey.of_values("disturbance", list(names)))
    return ScorecardPlan(seed_list, swept, kind, "--laws/--disturbances", str(seeds_text).strip(), cells,
                         {name: known[name] for name in names})
