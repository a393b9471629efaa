"""Sweep points: seeds x ``--set`` values; a point is the scenario with its keys set, validated like a file.

A :class:`SweepPlan` is the seeds, the swept keys with their values and an
optional ``--plant`` override. Its :meth:`~SweepPlan.points` are the product
(seed fastest); :meth:`~SweepPlan.scenario_of` makes a point's scenario with
:meth:`~consensus_mj.spec.schema.Scenario.with_values`: the swept key paths
(``controller.gamma``, ``plant.kv``, ``topology.graphs[0].pinned``), ``seed``
and ``plant.kind`` are set in the file's parsed data and validated again by
the file format. No TOML text is written. An error about a swept key names
the ``--set KEY=VALUE`` that was typed.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from ..core.enums import PlantKind
from .scenario import ScenarioError
from .schema import KEY_PATTERN, Scenario, one_line

__all__ = ["SweptKey", "SweepPoint", "SweepPlan", "point_scenario", "parse_seeds", "parse_set", "parse_value", "plan_points",
           "plan_of_table", "value_text", "MAX_POINTS", "SET_FLAG", "set_values", "CLI_FLAGS", "API_FLAGS"]

MAX_POINTS = 1_000_000
SET_FLAG = "--set"  # how a swept value is named in messages when it was typed on the command line
# How messages name the plan's arguments, by entry point (the command line's flags, the Python API's keywords).
CLI_FLAGS = {"seeds": "--seeds", "set": SET_FLAG, "plant": "--plant"}
API_FLAGS = {"seeds": "keyword seeds", "set": "keyword set", "plant": "keyword plant"}
_FLAGS_BY_ORIGIN = {SET_FLAG: CLI_FLAGS, API_FLAGS["set"]: API_FLAGS}


def parse_seeds(text: str, *, flag: str = "--seeds") -> tuple[int, ...]:
    """``"1-256"``, ``"1,5,9"``, ``"3"`` (or a mix, ``"1-4,9"``) as a tuple of distinct seeds, in order.

    Raises
    ------
    ScenarioError
        One line naming ``flag``.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)\s*(?:-\s*(\d+))?", part)
        if not match:
            raise ScenarioError(one_line(f"{flag}: expected seeds such as 1-256, 1,5,9 or 3, got {text!r}"))
        lo = int(match.group(1))
        hi = int(match.group(2)) if match.group(2) is not None else lo
        if hi < lo:
            raise ScenarioError(one_line(f"{flag}: expected a range low-high with low <= high, got {part!r}"))
        if hi >= 2**63 or len(seeds) + hi - lo + 1 > MAX_POINTS:
            raise ScenarioError(one_line(f"{flag}: expected at most {MAX_POINTS} seeds in [0, 2^63), got {part!r}"))
        seeds.extend(range(lo, hi + 1))
    return tuple(dict.fromkeys(seeds))


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML value (``0.5``, ``200``, ``true``, ``"x"``, ``[1, 2]``) or else a bare string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _split_values(text: str) -> list[str]:
    """Split ``V1,V2,...`` at commas outside brackets and quotes."""
    parts, depth, quote, start = [], 0, None, 0
    for i, c in enumerate(text):
        if quote:
            if c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def value_text(value: Any) -> str:
    """A swept value as ``runs.csv`` and ``summary.json`` write it (one text per value: what ``--resume`` matches).

    Booleans ``true`` / ``false``, numbers as Python's shortest round trip
    (``2``, ``0.5``), strings bare, arrays and tables as compact JSON.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value, default=str)
    return str(value)


@dataclass(frozen=True)
class SweptKey:
    """One swept key path and its values.

    Attributes
    ----------
    key : str
        A key path of the file format (``controller.gamma``).
    values : tuple
        The values (TOML values: numbers, booleans, strings, arrays, tables).
    texts : tuple of str
        Each value as the user typed it (named in messages); same length as ``values``.
    """

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]

    @classmethod
    def of_values(cls, key: str, values: Sequence[Any]) -> SweptKey:
        """A swept key whose values were not typed (a ``[sweep]`` table): named by :func:`value_text`."""
        return cls(key, tuple(values), tuple(value_text(v) for v in values))


def parse_set(text: str) -> SweptKey:
    """``KEY=V1,V2,...`` as a :class:`SweptKey`.

    Raises
    ------
    ScenarioError
        One line naming the ``--set`` argument.
    """
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(KEY_PATTERN, key):
        raise ScenarioError(one_line(f"--set {text}: expected KEY=V1,V2,... "
                                     "with KEY a key path such as controller.gamma"))
    texts = [v.strip() for v in _split_values(values)]
    parsed = [parse_value(v) for v in texts]
    if not values.strip() or any(v == "" for v in parsed):
        raise ScenarioError(one_line(f"--set {text}: expected at least one value and no empty values"))
    return SweptKey(key, tuple(parsed), tuple(texts))


def set_values(scenario: Scenario, sets: Sequence[str], *, command: str = "run") -> tuple[Scenario, dict[str, Any]]:
    """``scenario`` with each ``--set KEY=VALUE`` applied (one value per key), validated like a file; and the values set.

    Raises
    ------
    ScenarioError
        One line naming the ``--set`` argument: malformed, several values, a key given twice, or a bad value.
    """
    values: dict[str, Any] = {}
    labels: dict[str, str] = {}
    for text in sets:
        swept = parse_set(text)
        if len(swept.values) != 1:
            raise ScenarioError(one_line(f"--set {text}: {command} takes one value per key (consensus-mj sweep "
                                         "runs several)"))
        if swept.key in values:
            raise ScenarioError(one_line(f"--set {text}: {swept.key} is set twice"))
        values[swept.key], labels[swept.key] = swept.values[0], f"{SET_FLAG} {text}"
    if not values:
        return scenario, {}
    return scenario.with_values(values, labels=labels), values


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: its place in the plan, one value per swept key (in the plan's key order) and its seed.

    ``picks`` holds the position of each value among its key's values (which
    typed text names it).
    """

    index: int
    values: tuple[Any, ...]
    seed: int
    picks: tuple[int, ...] = ()

    @property
    def texts(self) -> tuple[str, ...]:
        """The values as ``runs.csv`` writes them (:func:`value_text`)."""
        return tuple(value_text(v) for v in self.values)


# Validated scenarios per (scenario, swept values): a plan's seeds share one (the scenario is kept to check identity).
_VALIDATED: dict[tuple, tuple[Scenario, Scenario]] = {}


def point_scenario(scenario: Scenario, values: dict[str, Any], labels: dict[str, str]) -> Scenario:
    """``scenario`` with a point's key paths set (``values``, ``seed`` among them), validated like a file.

    Each combination of the other values is validated once per ``scenario``
    object and shared by its seeds (``with_seed`` needs no revalidation), so
    the points of one combination share every table but the seed (and with
    them their graphs, schedule, compiled loop and certificate).

    Raises
    ------
    ScenarioError
        One line, under the label (``--set KEY=VALUE``) of the key it is about.
    """
    values = dict(values)
    seed = values.pop("seed")
    key = (id(scenario), tuple((k, repr(v)) for k, v in values.items()))
    found = _VALIDATED.get(key)
    if found is None or found[0] is not scenario:  # each combination of swept values is validated once
        if len(_VALIDATED) >= 4096:
            _VALIDATED.clear()
        base = scenario.with_values(values, labels={k: labels[k] for k in values if k in labels}) if values else scenario
        found = _VALIDATED[key] = (scenario, base)
    return found[1].with_seed(seed)  # a seed needs no revalidation


@dataclass(frozen=True)
class SweepPlan:
    """Seeds, swept keys and the ``--plant`` override; :meth:`points` is their product (seed fastest).

    Attributes
    ----------
    seeds : tuple of int
    swept : tuple of SweptKey
    plant : PlantKind or None
        ``--plant``: every point's ``plant.kind`` (None keeps the file's).
    origin : str
        How messages name a swept value: ``"--set"`` gives ``--set controller.gamma=0.5``.
    seeds_text : str
        The seeds as given (``"1-256"``), for provenance and the summary.
    """

    seeds: tuple[int, ...]
    swept: tuple[SweptKey, ...] = ()
    plant: PlantKind | None = None
    origin: str = SET_FLAG
    seeds_text: str = ""

    @property
    def keys(self) -> tuple[str, ...]:
        """The swept key paths, in the order of the columns of ``runs.csv``."""
        return tuple(s.key for s in self.swept)

    def __len__(self) -> int:
        return len(self.seeds) * math.prod(len(s.values) for s in self.swept)

    def points(self) -> list[SweepPoint]:
        """Every point: the product of the swept values (first key slowest), each with every seed."""
        return list(self.iter_points())

    def iter_points(self) -> Iterator[SweepPoint]:
        """:meth:`points` one at a time (a plan of a million points is never held in memory)."""
        choices = [range(len(s.values)) for s in self.swept]
        first = 0
        for picks in itertools.product(*choices):
            values = tuple(s.values[i] for s, i in zip(self.swept, picks))
            for j, seed in enumerate(self.seeds):
                yield SweepPoint(first + j, values, seed, picks)
            first += len(self.seeds)

    def labels_of(self, point: SweepPoint) -> dict[str, str]:
        """What the user typed for each key a point sets (messages name it): ``--set controller.gamma=0.5``."""
        flags = _FLAGS_BY_ORIGIN.get(self.origin, CLI_FLAGS)
        labels = {"seed": f"{flags['seeds']} {point.seed}"}
        for i, (swept, value) in enumerate(zip(self.swept, point.values)):
            text = swept.texts[point.picks[i]] if i < len(point.picks) else value_text(value)
            labels[swept.key] = f"{self.origin} {swept.key}={text}"
        if self.plant is not None:
            labels["plant.kind"] = f"{flags['plant']} {self.plant.value}"
        return labels

    def values_of(self, point: SweepPoint) -> dict[str, Any]:
        """The key paths a point sets and their values (``seed`` and ``plant.kind`` included)."""
        values: dict[str, Any] = dict(zip(self.keys, point.values))
        values["seed"] = int(point.seed)
        if self.plant is not None:
            values["plant.kind"] = self.plant.value
        return values

    def scenario_of(self, scenario: Scenario, point: SweepPoint) -> Scenario:
        """``scenario`` with the point's keys set, validated like a file.

        Raises
        ------
        ScenarioError
            One line, under the ``--set KEY=VALUE`` the error is about.
        """
        return point_scenario(scenario, self.values_of(point), self.labels_of(point))

    def describe(self) -> dict[str, Any]:
        """The plan as given (``seeds``, ``set`` texts, ``plant``): for provenance and ``summary.json``."""
        return {
            "seeds": self.seeds_text or ",".join(str(s) for s in self.seeds),
            "set": [f"{s.key}={','.join(s.texts)}" for s in self.swept],
            "plant": None if self.plant is None else self.plant.value,
        }


def _check_keys(swept: Sequence[SweptKey], plant: PlantKind | None, origin: str) -> None:
    flags = _FLAGS_BY_ORIGIN.get(origin, CLI_FLAGS)
    keys = [s.key for s in swept]
    for key in keys:
        if keys.count(key) > 1:
            raise ScenarioError(one_line(f"{origin} {key}: given twice"))
        if key == "seed":
            raise ScenarioError(one_line(f"{origin} seed: sweep seeds with {flags['seeds']}"))
        if key == "plant.kind" and plant is not None:
            raise ScenarioError(one_line(f"{flags['plant']}: {origin} plant.kind sweeps the plant already"))


def _plant_kind(plant: str | PlantKind | None, flag: str = "--plant") -> PlantKind | None:
    if plant is None or isinstance(plant, PlantKind):
        return plant
    try:
        return PlantKind(plant)
    except ValueError:
        choices = ", ".join(k.value for k in PlantKind)
        raise ScenarioError(one_line(f"{flag}: expected one of {choices}, got {plant!r}")) from None


def plan_points(seeds: str, sets: Sequence[str | SweptKey] = (), *, plant: str | PlantKind | None = None,
                flags: dict[str, str] | None = None) -> SweepPlan:
    """A :class:`SweepPlan` from ``--seeds`` text, ``--set`` texts (or parsed keys) and ``--plant``.

    ``flags`` names them in messages (default :data:`CLI_FLAGS`; the Python API's is :data:`API_FLAGS`).

    Raises
    ------
    ScenarioError
        A bad seed list, ``--set`` argument or plant, a key given twice, or more than :data:`MAX_POINTS` points.
    """
    flags = flags or CLI_FLAGS
    swept = tuple(parse_set(s) if isinstance(s, str) else s for s in sets)
    kind = _plant_kind(plant, flags["plant"])
    _check_keys(swept, kind, flags["set"])
    plan = SweepPlan(parse_seeds(seeds, flag=flags["seeds"]), swept, kind, flags["set"], str(seeds).strip())
    if len(plan) > MAX_POINTS:
        raise ScenarioError(f"{flags['set']}: {len(plan)} points is more than {MAX_POINTS}")
    return plan


def plan_of_table(scenario: Scenario) -> SweepPlan | None:
    """The plan of the scenario's own ``[sweep]`` table (what ``check`` runs for its sweep bounds); None without one.

    Raises
    ------
    ScenarioError
        More than :data:`MAX_POINTS` points (one line naming the file).
    """
    table = scenario.sweep
    if table is None:
        return None
    origin = f"{scenario.source}: sweep.set"
    swept = tuple(SweptKey.of_values(key, values) for key, values in table.set.items())
    _check_keys(swept, None, origin)
    plan = SweepPlan(parse_seeds(table.seeds, flag=f"{scenario.source}: sweep.seeds"), swept, None, origin,
                     table.seeds.strip())
    if len(plan) > MAX_POINTS:
        raise ScenarioError(f"{scenario.source}: sweep: {len(plan)} points is more than {MAX_POINTS}")
    return plan
