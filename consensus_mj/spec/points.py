"""Sweep points: seeds x ``--set`` values, each applied to the file's TOML data and validated like a file.

A point is a seed and one value per swept key. It is applied by editing the
parsed TOML data of the scenario file (``tomllib``) at the key path
(``controller.gamma``, ``plant.kv``, ``topology.graphs[0].pinned``), writing
it back as TOML text and parsing that with
:func:`~consensus_mj.spec.scenario.parse_scenario`: every point is checked
exactly as a scenario file would be.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .scenario import ROBOT_MODELS, Scenario, ScenarioError, parse_scenario
from .schema import one_line

__all__ = ["SweepPlan", "parse_seeds", "parse_set", "parse_value", "plan_points", "apply_point", "toml_dumps", "MAX_POINTS"]

MAX_POINTS = 1_000_000
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*")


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


def parse_set(text: str) -> tuple[str, tuple]:
    """``KEY=V1,V2,...`` as ``(key, values)``.

    Raises
    ------
    ScenarioError
        One line naming the ``--set`` argument.
    """
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or not _KEY.fullmatch(key):
        raise ScenarioError(one_line(f"--set {text}: expected KEY=V1,V2,... with KEY a key path such as controller.gamma"))
    parsed = [parse_value(v) for v in _split_values(values)]
    if not values.strip() or any(v == "" for v in parsed):
        raise ScenarioError(one_line(f"--set {text}: expected at least one value and no empty values"))
    return key, tuple(parsed)


@dataclass(frozen=True)
class SweepPlan:
    """Seeds and swept ``(key, values)``; :meth:`points` is their product (seed fastest)."""

    seeds: tuple[int, ...]
    sets: tuple[tuple[str, tuple], ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(key for key, _ in self.sets)

    def points(self) -> list[tuple[tuple, int]]:
        """Every ``(values, seed)``: values in the order of :attr:`keys`."""
        combos = list(itertools.product(*(values for _, values in self.sets))) if self.sets else [()]
        return [(combo, seed) for combo in combos for seed in self.seeds]

    def __len__(self) -> int:
        return len(self.seeds) * math.prod(len(v) for _, v in self.sets)


def plan_points(seeds: str, sets: list[str] | tuple[tuple[str, tuple], ...]) -> SweepPlan:
    """A :class:`SweepPlan` from ``--seeds`` text and ``--set`` texts (or parsed pairs)."""
    parsed = tuple(parse_set(s) if isinstance(s, str) else (s[0], tuple(s[1])) for s in sets)
    keys = [k for k, _ in parsed]
    for k in keys:
        if keys.count(k) > 1:
            raise ScenarioError(f"--set {k}: given twice")
        if k == "seed":
            raise ScenarioError("--set seed: sweep seeds with --seeds")
    plan = SweepPlan(parse_seeds(seeds), parsed)
    if len(plan) > MAX_POINTS:
        raise ScenarioError(f"--set: {len(plan)} points is more than {MAX_POINTS}")
    return plan


def _path(key: str) -> list[str | int]:
    return [int(p[1:-1]) if p.startswith("[") else p for p in re.findall(r"[A-Za-z_][A-Za-z0-9_]*|\[\d+\]", key)]


def _assign(data: dict, key: str, value: Any) -> None:
    node: Any = data
    parts = _path(key)
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise ScenarioError(f"--set {key}: no entry [{part}] in the scenario file")
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ScenarioError(f"--set {key}: {part} is not inside a table")
            if part not in node:
                node[part] = [] if isinstance(nxt, int) else {}
            node = node[part]
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ScenarioError(f"--set {key}: no entry [{last}] in the scenario file")
        node[last] = value
    else:
        if not isinstance(node, dict):
            raise ScenarioError(f"--set {key}: the key's parent is not a table")
        node[last] = value


def apply_point(scenario: Scenario, keys: tuple[str, ...], values: tuple, seed: int, *,
                base_dir: Path | None = None) -> Scenario:
    """``scenario`` (its file's bytes) with ``seed`` and ``keys = values`` set, validated like a file.

    Returns
    -------
    Scenario
        ``source_bytes`` is the TOML text of the point (what a run of it would read).

    Raises
    ------
    ScenarioError
        One line: ``--set KEY=VALUE: <the file's error>``.
    """
    data = tomllib.loads(scenario.source_bytes.decode("utf-8"))
    data = copy.deepcopy(data)
    robot = data.get("plant", {}).get("robot") if isinstance(data.get("plant"), dict) else None
    if isinstance(robot, str) and robot not in ROBOT_MODELS:
        data["plant"]["robot"] = scenario.plant.robot  # resolved (absolute) path: the point file can live anywhere
    data["seed"] = int(seed)
    for key, value in zip(keys, values):
        _assign(data, key, value)
    text = toml_dumps(data)
    try:
        return parse_scenario(text, source=scenario.source, default_name=scenario.name, base_dir=base_dir)
    except ScenarioError as error:
        shown = ", ".join(f"{k}={json.dumps(v)}" for k, v in zip(keys, values)) or f"seed={seed}"
        message = str(error)
        # Name the --set key whose value the file's error is about, if one is.
        culprit = next((f"{k}={json.dumps(v)}" for k, v in zip(keys, values) if f": {k}" in message or f": {k}." in message
                        or f": {k}[" in message), None)
        raise ScenarioError(one_line(f"--set {culprit or shown}: {message}")) from None


# ------------------------------------------------------------ TOML writer ---


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "isoformat"):
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def toml_dumps(data: dict, prefix: str = "") -> str:
    """TOML text of ``data`` (tables, arrays of tables, scalars); ``tomllib.loads`` gives ``data`` back."""
    lines, tables = [], []
    for key, value in data.items():
        if (isinstance(value, dict) and value) or _is_table_array(value):
            tables.append((key, value))
        else:
            lines.append(f"{json.dumps(key)} = {_value(value)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}{json.dumps(key)}"
        if isinstance(value, dict):
            out += f"\n[{name}]\n" + toml_dumps(value, prefix=name + ".")
        else:
            for item in value:
                out += f"\n[[{name}]]\n" + toml_dumps(item, prefix=name + ".")
    return out
