"""A scenario with its seeded values drawn: everything a run needs.

Random elements (``{ uniform = [low, high] }`` values and generated graphs)
are drawn from one ``numpy.random.Generator`` seeded with the scenario's
seed, in a fixed order (graphs, positions, reference offsets), so a scenario
and a seed fix every number of a run. No gain is checked here: that is the
proof stage of the pipeline (:mod:`consensus_mj.sim.proof`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.reference import Reference
from ..model.topology import Graph, Schedule, random_spanning_graph
from .scenario import Scenario, ScenarioError, Uniform

__all__ = ["Setup", "realize"]


@dataclass(frozen=True)
class Setup:
    """A realized scenario.

    Attributes
    ----------
    scenario : Scenario
    graphs : tuple of Graph
        Topology modes, agents 0-based.
    schedule : Schedule
        Switching signal over the modes.
    initial_positions : ndarray, shape (n, A)
    reference : Reference
    """

    scenario: Scenario
    graphs: tuple[Graph, ...]
    schedule: Schedule
    initial_positions: np.ndarray
    reference: Reference

    def modes(self) -> np.ndarray:
        """Topology mode at each control sample, shape (K + 1,)."""
        s = self.scenario
        return self.schedule.modes_at_samples(s.n_control_steps() + 1, s.control_period)

    def used_modes(self) -> list[int]:
        """Modes that the schedule activates during the run, ascending."""
        return sorted(set(int(m) for m in np.unique(self.modes())))


def realize(scenario: Scenario) -> Setup:
    """Draw the seeded values of ``scenario``.

    Raises
    ------
    ScenarioError
        An explicit graph leaves an agent unreachable from the leader (Lemma 2).
    """
    s = scenario
    rng = np.random.default_rng(s.seed)
    graphs = _build_graphs(s, rng)
    if isinstance(s.initial_positions, Uniform):
        positions = rng.uniform(s.initial_positions.low, s.initial_positions.high, size=(s.n_agents, s.n_axes))
    else:
        positions = np.array(s.initial_positions, copy=True)
    offsets = np.array([rng.uniform(o.low, o.high) if isinstance(o, Uniform) else o for o in s.reference_offsets])
    n_sines = max((len(terms) for terms in s.reference_sines), default=0)
    sine_table = np.zeros((3, s.n_axes, n_sines))
    for a, terms in enumerate(s.reference_sines):
        for j, term in enumerate(terms):
            sine_table[:, a, j] = term
    reference = Reference(
        offset=offsets,
        velocity=np.array(s.reference_velocities),
        amplitude=sine_table[0],
        frequency=sine_table[1],
        phase=sine_table[2],
    )
    positions.setflags(write=False)
    return Setup(scenario=s, graphs=graphs, schedule=_build_schedule(s, graphs), initial_positions=positions, reference=reference)


def _build_graphs(s: Scenario, rng: np.random.Generator) -> tuple[Graph, ...]:
    if s.generated is not None:
        roots = rng.integers(0, s.n_agents, size=s.generated.modes)
        return tuple(
            random_spanning_graph(
                s.n_agents,
                rng,
                extra_edges=s.generated.extra_edges,
                root=int(root),
                pin_gain=s.generated.pin_gain,
                n_pinned=s.generated.pinned,
                name=f"g{i + 1}",
            )
            for i, root in enumerate(roots)
        )
    graphs = []
    for g, spec in enumerate(s.graphs):
        edges = np.array(spec.edges, dtype=float).reshape(-1, 3)
        pinning = np.zeros(s.n_agents)
        for agent, gain in spec.pinning:
            pinning[agent] = gain
        graph = Graph(
            n_agents=s.n_agents,
            receivers=edges[:, 0].astype(np.int64),
            senders=edges[:, 1].astype(np.int64),
            weights=edges[:, 2],
            pinning=pinning,
            name=spec.name,
        )
        missing = graph.unreachable()
        if missing.size:
            listed = ", ".join(str(i + 1) for i in missing[:10]) + (" ..." if missing.size > 10 else "")
            raise ScenarioError(
                f"{s.source}: topology.graphs[{g}]: agent(s) {listed} cannot be reached from the leader "
                "(Lemma 2 needs a path from a pinned agent to every agent)"
            )
        graphs.append(graph)
    return tuple(graphs)


def _build_schedule(s: Scenario, graphs: tuple[Graph, ...]) -> Schedule:
    if s.switch_sequence:
        names = [g.name for g in graphs]
        return Schedule(
            switch_times=np.array(s.switch_times),
            sequence=np.array([names.index(n) for n in s.switch_sequence], dtype=np.int64),
        )
    if s.switch_period is not None and len(graphs) > 1:
        return Schedule.cycle(len(graphs), s.switch_period, s.duration)
    return Schedule.fixed()


MUJOCO_AXES = ("x", "y")


def physics_substeps(scenario: Scenario) -> int:
    """Physics steps per control period on the MuJoCo plant.

    Raises
    ------
    ScenarioError
        ``controller.control_period`` is not an integer multiple of
        ``plant.timestep``, or an axis is not one the robots move on.
    """
    s = scenario
    if any(axis not in MUJOCO_AXES for axis in s.axes):
        raise ScenarioError(f"{s.source}: axes: the MuJoCo robots move in x and y, got {list(s.axes)}")
    ratio = s.control_period / s.plant.timestep
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-9 * ratio:
        raise ScenarioError(
            f"{s.source}: controller.control_period: expected an integer multiple of plant.timestep = "
            f"{s.plant.timestep} s, got {s.control_period} s (ratio {ratio:.6g})"
        )
    return substeps
