"""The checks of a scenario that relate its tables, and the values they settle.

Called by the model validator of :class:`~consensus_mj.spec.schema.Scenario`
once every table is valid on its own. Each check raises the one-line
``"scenario"`` error of :func:`~consensus_mj.spec.schema.fail` at its key
path; what a file may leave implicit is settled on the (frozen) model here,
once, so that code reads one resolved value per key.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.enums import LawKind, PlantKind, Robot
from .schema import (
    AXIS_NAMES,
    FORCE_LIMIT_SPEED,
    MUJOCO_MAX_ACCELERATION,
    MAX_ORDER,
    MAX_RECORD_BYTES,
    MAX_SAMPLES,
    MAX_SWITCHES,
    MUJOCO_AXES,
    XiPerAxis,
    _readonly,
    _settle,
    fail,
    fmt,
)

if TYPE_CHECKING:
    from .schema import AxisReference, Scenario

__all__ = ["settle", "safe_name", "default_imp_poles"]


def safe_name(stem: str) -> str:
    """A run name from a file stem: other characters become ``_``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", stem)
    if not name or not name[0].isascii() or not name[0].isalnum():
        name = "scenario" + ("-" + name if name else "")
    return name[:100]


def settle(s: "Scenario", default_name: str) -> None:
    """Check what relates tables; settle the implicit values (name, transient, C, xi0, K, graph names)."""
    n, axes = s.agents, tuple(s.axes)
    if s.name is None:
        _settle(s, "name", safe_name(default_name))
    positions = s.initial.positions
    if isinstance(positions, np.ndarray) and positions.shape != (n, len(axes)):
        fail("initial.positions", f"expected shape ({n}, {len(axes)}) (agents, axes), got {positions.shape}")
    for axis in AXIS_NAMES:
        if getattr(s.reference, axis) is not None and axis not in axes:
            fail(f"reference.{axis}", f"unknown key (expected one of: {', '.join(axes)})")
    filled: dict[str, AxisReference] = {a: s.reference.axis(a) for a in axes}
    _settle(s, "reference", s.reference.model_copy(update=filled))
    if s.transient is None:
        _settle(s, "transient", s.duration / 2.0)
    _check_topology(s, n)
    _check_disturbance(s, n, axes)
    _check_extra(s, axes)
    _check_observer(s)
    _check_imp(s)
    _check_timing(s, n, len(axes))
    _check_formation(s, n, axes)


def _check_topology(s: "Scenario", n: int) -> None:
    topo = s.topology
    if (topo.graphs is None) == (topo.generate is None):
        fail("topology", "expected exactly one of 'graphs' (explicit) or 'generate' (random)")
    if topo.graphs is not None:
        graphs = tuple(_check_graph(graph, g, n) for g, graph in enumerate(topo.graphs))
        names = [g.name for g in graphs]
        for g, name in enumerate(names):
            if names.index(name) != g:
                fail(f"topology.graphs[{g}].name", f"duplicate graph name {name!r}")
        topo = topo.model_copy(update={"graphs": graphs})
    else:
        gen = topo.generate
        assert gen is not None  # exactly one of graphs and generate (checked above)
        extra = n if gen.extra_edges is None else gen.extra_edges
        if extra > n * (n - 1):
            fail("topology.generate.extra_edges", f"expected at most agents (agents - 1) = {n * (n - 1)}, got {extra}")
        if gen.pinned > n:
            fail("topology.generate.pinned", f"expected at most {n} pinned agents (agents = {n}), got {gen.pinned}")
        topo = topo.model_copy(update={"generate": gen.model_copy(update={"extra_edges": extra})})
    _settle(s, "topology", topo)
    _check_switching(s, topo.mode_names)


def _check_graph(graph, g: int, n: int):
    where = f"topology.graphs[{g}]"
    if len(graph.edges) > n * (n - 1):
        fail(f"{where}.edges", f"expected at most agents (agents - 1) = {n * (n - 1)} edges, got {len(graph.edges)}")
    seen: set[tuple[int, int]] = set()
    for e, (receiver, sender, _) in enumerate(graph.edges):
        key = f"{where}.edges[{e}]"
        for agent in (receiver, sender):
            if not 1 <= agent <= n:
                fail(key, f"agent {agent} does not exist (agents are 1..{n})")
        if receiver == sender:
            fail(key, f"self-loop on agent {receiver} (a_ii must be 0)")
        if (receiver, sender) in seen:
            fail(key, f"duplicate edge [{receiver}, {sender}]")
        seen.add((receiver, sender))
    pinned: set[int] = set()
    for p, (agent, _) in enumerate(graph.pinned):
        key = f"{where}.pinned[{p}]"
        if not 1 <= agent <= n:
            fail(key, f"agent {agent} does not exist (agents are 1..{n})")
        if agent in pinned:
            fail(key, f"agent {agent} is pinned twice")
        pinned.add(agent)
    return graph if graph.name is not None else graph.model_copy(update={"name": f"g{g + 1}"})


def _check_switching(s: "Scenario", names: tuple[str, ...]) -> None:
    topo, duration, h = s.topology, s.duration, s.controller.control_period
    period = topo.period
    if period is not None:
        if period < h:
            fail("topology.period", f"expected a period >= controller.control_period = {fmt(h)} s, got {period} s")
        if duration / period > MAX_SWITCHES:
            fail("topology.period", f"expected at most {MAX_SWITCHES} switches in the run (duration / period), "
                                    f"got {duration / period:.3g}")
    if topo.switch_times is not None or topo.sequence is not None:
        if period is not None:
            fail("topology.period", "give either 'period' or 'switch_times' with 'sequence', not both")
        if topo.switch_times is None or topo.sequence is None:
            fail("topology", "'switch_times' and 'sequence' go together")
        raw = topo.switch_times
        for j in range(1, len(raw)):
            if not raw[j] > raw[j - 1]:
                fail(f"topology.switch_times[{j}]", "expected strictly increasing times > 0 s")
        # Times beyond the duration are allowed (never reached): a shortened
        # run (--duration) of a scenario stays valid. They are bounded (1e6 s).
        if len(topo.sequence) != len(raw) + 1:
            fail("topology.sequence", f"expected {len(raw) + 1} graph names (one more than switch_times), "
                                      f"got {len(topo.sequence)}")
        for j, name in enumerate(topo.sequence):
            if name not in names:
                shown = ", ".join(names[:10]) + (" ..." if len(names) > 10 else "")
                fail(f"topology.sequence[{j}]", f"no graph named {name!r} (graphs: {shown})")
    elif period is None and len(names) > 1:
        fail("topology", f"{len(names)} graphs need a switching rule: 'period' or 'switch_times' with 'sequence'")


def _check_disturbance(s: "Scenario", n: int, axes: tuple[str, ...]) -> None:
    dist = s.disturbance
    W = dist.W
    if W.ndim != 2 or W.shape[0] != W.shape[1] or W.shape[0] == 0:
        fail("disturbance.W", f"expected a square (m, m) matrix, got shape {W.shape}")
    m = W.shape[0]
    if m > MAX_ORDER:
        fail("disturbance.W", f"expected an exosystem order m <= {MAX_ORDER}, got {m}")
    C = dist.C if dist.C is not None else _readonly(np.eye(m)[0])
    if C.shape != (m,):
        fail("disturbance.C", f"expected {m} entries to match W ({m}x{m}), got {C.shape[0]}")
    from ..model.exosystem import growing_mode  # scipy: imported when a scenario is checked, not with the package

    growing = growing_mode(W)
    if growing is not None:
        fail("disturbance.W", growing)
    A = len(axes)
    xi0 = np.zeros((n, A, m))
    value = dist.xi0
    if isinstance(value, XiPerAxis):
        for axis in AXIS_NAMES:
            arr = getattr(value, axis)
            if arr is None:
                continue
            if axis not in axes:
                fail(f"disturbance.xi0.{axis}", f"unknown key (expected one of: {', '.join(axes)})")
            if arr.shape not in ((m,), (n, m)):
                fail(f"disturbance.xi0.{axis}", f"expected shape ({m},) or ({n}, {m}), got {arr.shape}")
            xi0[:, axes.index(axis), :] = arr
    elif value is not None:
        if value.shape not in ((m,), (n, A, m)):
            fail("disturbance.xi0", f"expected shape ({m},) or ({n}, {A}, {m}) (agents, axes, m), got {value.shape}")
        xi0[...] = value
    elif dist.enabled:
        fail("disturbance.xi0", "missing (expected the exosystem's initial state; or set enabled = false)")
    if not dist.enabled:
        xi0[...] = 0.0
    _settle(s, "disturbance", dist.model_copy(update={"C": C, "xi0": _readonly(xi0)}))


def _observer_model(s: "Scenario") -> tuple[np.ndarray, np.ndarray, str, str]:
    """The observer's ``(W, C)`` (default the disturbance's) and the keys that name them in messages."""
    obs, d = s.observer, s.disturbance
    assert d.C is not None  # settled by _check_disturbance
    W = obs.W if obs.W is not None else d.W
    w_key = "observer.W" if obs.W is not None else "disturbance.W"
    if W.ndim != 2 or W.shape[0] != W.shape[1] or W.shape[0] == 0:
        fail("observer.W", f"expected a square (m, m) matrix, got shape {W.shape}")
    m = W.shape[0]
    if m > MAX_ORDER:
        fail("observer.W", f"expected an exosystem order m <= {MAX_ORDER}, got {m}")
    from ..model.exosystem import growing_mode

    growing = growing_mode(W) if obs.W is not None else None  # (the disturbance's W is checked with it)
    if growing is not None:
        fail("observer.W", growing)
    if obs.C is not None:
        C, c_key = obs.C, "observer.C"
    elif obs.W is None or m == d.W.shape[0]:
        C, c_key = d.C, "disturbance.C"
    else:
        C, c_key = _readonly(np.eye(m)[0]), "observer.C"
    if C.shape != (m,):
        fail(c_key, f"expected {m} entries to match the observer's W ({m}x{m}), got {C.shape[0]}")
    return W, C, w_key, c_key


def _check_observer(s: "Scenario") -> None:
    obs = s.observer
    W, C, w_key, c_key = _observer_model(s)
    m = W.shape[0]
    needed = obs.enabled and s.controller.law == LawKind.DOBC  # the only law that runs observer (21)
    if obs.K is not None and obs.poles is not None:
        fail("observer.poles", "give either K or poles, not both")
    if obs.poles is not None or needed:
        from ..model import analysis  # scipy: only when a check needs it
    if obs.poles is not None:
        K = _placed_gain(obs, W, C, m, analysis)
    elif obs.K is not None:
        K = obs.K
        if K.shape != (m,):
            fail("observer.K", f"expected {m} entries to match W ({m}x{m}), got {K.shape[0]}")
    elif needed:
        fail("observer.K", "missing (expected the observer gain K, or poles; or set enabled = false)")
    else:
        K = _readonly(np.zeros(m))
    if needed and not analysis.is_observable(W, C):
        # Name the key the user gave: an all-zero observer.W is not disturbance.C's fault.
        key, other = (w_key, c_key) if obs.W is not None else (c_key, w_key)
        fail(key, f"({w_key}, {c_key}) is not observable: the observer (21) cannot converge (with {other} as given)")
    _settle(s, "observer", obs.model_copy(update={"K": K, "W": _readonly(W), "C": _readonly(C)}))
    if s.controller.law == LawKind.PYTHON and s.controller.object is None:
        fail("controller.object", "missing (law 'python' needs 'module:factory', the factory of your Controller)")
    if s.controller.law == LawKind.PYTHON:
        impaired = [key for key, on in (("network.delay", s.network.delay > 0), ("network.loss", s.network.loss > 0),
                                        ("sensing.position_noise", s.sensing.position_noise > 0)) if on]
        if impaired:
            fail(impaired[0], "the network and sensing impairments run the compiled laws (dobc, law7, eso, pi, imp); "
                              "a 'python' law sees exact, current states: set it to 0 or choose a compiled law")


def default_imp_poles(W: np.ndarray) -> np.ndarray:
    """``controller.imp_poles`` by default: ``-(2 j - 1) omega / m``, ``j = 1..m``, ``omega`` the fastest frequency of ``W`` (or 1).

    For the paper's ``W`` (``omega = 2``): -1, -3 (docs/robustness.md gives the reasons and the measured margins).
    """
    m = W.shape[0]
    omega = float(np.max(np.abs(np.linalg.eigvals(W).imag))) if m else 0.0
    omega = omega if omega > 0 else 1.0
    return -omega * (2.0 * np.arange(1, m + 1) - 1.0) / m


def _check_imp(s: "Scenario") -> None:
    """``controller.imp_poles``: settled to the poles the internal model's injection is placed at (law 'imp')."""
    c, obs = s.controller, s.observer
    assert obs.W is not None and obs.C is not None  # settled by _check_observer
    W, C, m = obs.W, obs.C, obs.W.shape[0]
    key = "controller.imp_poles"
    if c.imp_poles is None:
        poles = default_imp_poles(W).astype(complex)
    else:
        raw = c.imp_poles
        if raw.ndim == 2 and raw.shape[1] != 2:
            fail(key, f"expected {m} numbers or [re, im] pairs, got shape {raw.shape}")
        requested = c.requested_imp_poles()
        assert requested is not None
        poles = requested
        if poles.shape != (m,):
            fail(key, f"expected {m} poles to match the observer's W ({m}x{m}), got {poles.shape[0]}")
        if len(set(np.round(poles, 12))) != m:
            fail(key, "expected distinct poles (C has one output)")
        if not np.allclose(np.sort_complex(poles), np.sort_complex(poles.conj())):
            fail(key, "expected poles closed under complex conjugation")
        if not np.all(poles.real < 0):
            fail(key, f"expected poles in the open left half plane, got {_poles_text(poles)}")
    if c.law == LawKind.IMP:
        from ..model import analysis  # scipy: only when a check needs it

        if not analysis.is_observable(W, C):
            fail(key, "(W, C) of the observer's model is not observable: the internal model's poles cannot be placed")
        if np.any(np.abs(np.linalg.eigvals(W)) < 1e-9):
            fail("controller.law", "'imp': the observer's W has an eigenvalue at 0, a constant mode law (7)'s integrator v "
                                   "already carries (two integrators of the same consensus term: no asymptotic "
                                   "stability); use 'pi' or 'law7' for a constant wind")
    settled = np.stack([poles.real, poles.imag], axis=1) if np.any(poles.imag) else poles.real
    _settle(s, "controller", c.model_copy(update={"imp_poles": _readonly(np.array(settled, dtype=float))}))


def _poles_text(poles: np.ndarray) -> str:
    return "[" + ", ".join(f"{p.real:g}" if p.imag == 0 else f"{p.real:g}{p.imag:+g}j" for p in poles) + "]"


def _check_extra(s: "Scenario", axes: tuple[str, ...]) -> None:
    """Each extra wind component's shapes against the axes; directions settled to unit vectors."""
    A, settled = len(axes), []  # type: tuple[int, list[Any]]
    for i, c in enumerate(s.disturbance.extra):
        where = f"disturbance.extra[{i}]"
        if c.kind == "steps":
            if c.values.shape != (len(c.times), A):
                fail(f"{where}.values", f"expected shape ({len(c.times)}, {A}) (one row of {A} per time), got {c.values.shape}")
            for j in range(1, len(c.times)):
                if not c.times[j] > c.times[j - 1]:
                    fail(f"{where}.times[{j}]", "expected strictly increasing times")
            settled.append(c)
            continue
        direction = c.direction if c.direction is not None else np.eye(A)[0]
        if direction.shape != (A,):
            fail(f"{where}.direction", f"expected {A} entries (one per axis {list(axes)}), got {direction.shape[0]}")
        largest = float(np.max(np.abs(direction)))
        if not largest > 0:
            fail(f"{where}.direction", "expected a direction that is not all zeros")
        unit = direction / largest  # scaled first: [1e-200, 1e-200] has a norm below the smallest float
        settled.append(c.model_copy(update={"direction": _readonly(unit / float(np.linalg.norm(unit)))}))
    if s.disturbance.extra:
        _settle(s, "disturbance", s.disturbance.model_copy(update={"extra": tuple(settled)}))


def _placed_gain(obs, W: np.ndarray, C: np.ndarray, m: int, analysis) -> np.ndarray:
    raw = obs.poles
    if raw.ndim == 2 and raw.shape[1] != 2:
        fail("observer.poles", f"expected {m} numbers or [re, im] pairs, got shape {raw.shape}")
    poles = obs.requested_poles()
    if poles.shape != (m,):
        fail("observer.poles", f"expected {m} poles to match W, got {poles.shape[0]}")
    if not analysis.is_observable(W, C):
        fail("observer.poles", "(W, C) is not observable, poles cannot be placed")
    if len(set(np.round(poles, 12))) != m:
        fail("observer.poles", "expected distinct poles (C has one output)")
    if not np.allclose(np.sort_complex(poles), np.sort_complex(poles.conj())):
        fail("observer.poles", "expected poles closed under complex conjugation")
    try:
        K = np.asarray(analysis.place_observer(W, C, poles), dtype=float)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
        fail("observer.poles", f"pole placement failed ({' '.join(str(error).split())})")
    if not np.all(np.isfinite(K)):
        fail("observer.poles", "pole placement failed (the gain is not finite)")
    return _readonly(K)


def _check_timing(s: "Scenario", n: int, A: int) -> None:
    duration, h = s.duration, s.controller.control_period
    steps = duration / h
    if steps > MAX_SAMPLES * (1 + 1e-9):
        fail("controller.control_period", f"{steps:.4g} control steps (duration / control_period) is more than 5e7")
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        fail("duration", f"expected a whole number of control periods ({fmt(h)} s), got {fmt(duration)} s")
    steps = round(steps)
    stride = 1
    rate = s.recording.rate
    if rate is not None:
        per_sample = rate * h  # stored samples per control sample
        ratio = 1.0 / per_sample
        if per_sample > 1 + 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) > steps:
            fail("recording.rate", f"expected the control rate {1 / h:g} Hz divided by a whole number of at most "
                                   f"the run's {steps} control steps, got {rate:g} Hz")
        stride = int(round(ratio))
    record_bytes = 5 * 8 * (steps // stride + 2) * n * A
    if record_bytes > MAX_RECORD_BYTES:
        fail("duration",
             f"the recorded arrays would take {record_bytes / 2**30:.1f} GiB (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB): "
             "shorten the run, lower recording.rate or lengthen controller.control_period")
    assert s.transient is not None  # settled by settle
    if not s.transient < duration:
        fail("transient", f"expected a time in [0, duration = {fmt(duration)}) s, got {s.transient}")
    plant = s.plant
    if plant.kind == PlantKind.MUJOCO:
        ratio = h / plant.timestep
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            fail("controller.control_period",
                 f"expected an integer multiple of plant.timestep = {fmt(plant.timestep)} s, got {fmt(h)} s (ratio {ratio:.6g})")
        if any(axis not in MUJOCO_AXES for axis in s.axes):
            fail("axes", f"the MuJoCo robots move in x and y, got {list(s.axes)}")
        if plant.robot == Robot.DIFF_DRIVE and tuple(s.axes) != MUJOCO_AXES:
            fail("axes", f"a differential-drive robot needs both axes ['x', 'y'], got {list(s.axes)}")
        peak = plant.kv * FORCE_LIMIT_SPEED / plant.mass
        if plant.robot != Robot.DIFF_DRIVE and peak > MUJOCO_MAX_ACCELERATION:
            fail("plant.kv", f"the servo can accelerate a robot by kv x {FORCE_LIMIT_SPEED:g} m/s / mass = {peak:.3g} m/s^2, "
                             f"beyond what MuJoCo integrates ({MUJOCO_MAX_ACCELERATION:g} m/s^2: it resets the state); "
                             "lower plant.kv or raise plant.mass")



def footprint(s: "Scenario") -> float:
    """The robots' footprint radius [m] (``plant.robot``'s shell about its controlled point; the ideal plant's robots too)."""
    from ..resources import robot_file
    from .robot import footprint_radius

    wheeled = s.plant.robot == Robot.DIFF_DRIVE
    return footprint_radius(robot_file(s.plant.robot), wheeled=wheeled, handle_offset=s.plant.handle_offset)


def _check_formation(s: "Scenario", n: int, axes: tuple[str, ...]) -> None:
    """``[formation]`` offsets of shape (agents, axes), a rotation only in the x-y plane; ``[safety]`` settled and checked."""
    from ..model.formation import closest_places

    f, safety = s.formation, s.safety
    if f.offsets is not None and f.offsets.shape != (n, len(axes)):
        fail("formation.offsets", f"expected shape ({n}, {len(axes)}) (agents, axes), got {f.offsets.shape}")
    if f.rotation_rate and f.offsets is None:
        fail("formation.rotation_rate", "a rotation needs formation.offsets")
    if f.rotation_rate and not {"x", "y"} <= set(axes):
        fail("formation.rotation_rate", f"the shape turns in the x-y plane: needs axes x and y, got {list(axes)}")
    updates: dict[str, Any] = {}
    if safety.enabled is None:
        updates["enabled"] = f.offsets is not None
    if safety.radius is None:
        updates["radius"] = 2.0 * footprint(s) + safety.margin
    if updates:
        _settle(s, "safety", safety.model_copy(update=updates))
    radius = s.safety.radius
    assert radius is not None
    h = s.controller.control_period
    if s.safety.enabled and s.safety.gain * h > 1.0 + 1e-12:
        fail("safety.gain", f"expected gain x control_period <= 1 (the barrier may not shrink by more than itself in "
                            f"one period), got {fmt(s.safety.gain)} x {fmt(h)} s = {fmt(s.safety.gain * h)}")
    if f.offsets is not None:
        distance, i, j = closest_places(f.offsets)
        if distance < radius:
            turning = " (the rotation keeps every distance)" if f.rotation_rate else ""
            fail("formation.offsets", f"agents {i + 1} and {j + 1} have places {distance:.4g} m apart at t = 0 s{turning}, "
                                      f"closer than the safety distance safety.radius = {radius:.4g} m")
