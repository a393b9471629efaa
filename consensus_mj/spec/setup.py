"""A scenario with its seeded values drawn: everything a run needs.

Random elements (``{ uniform = [low, high] }`` values and generated graphs)
are drawn from one ``numpy.random.Generator`` seeded with the scenario's
seed, in a fixed order (graphs, positions, reference offsets, then one
63-bit integer, :attr:`Setup.impairment_seed`), so a scenario and a seed
fix every number of a run. The impairment seed seeds the run's two
impairment streams, in this order (``SeedSequence(impairment_seed).spawn(2)``,
:mod:`consensus_mj.control.network`): the position noise (standard normal
draws of shape ``(block, n, A)``, blocks of
:data:`~consensus_mj.control.network.DRAW_BLOCK` samples) and the message
losses (uniform draws of shape ``(block, links)``, a message lost when its
draw is below ``[network] loss``). It is drawn whether or not the scenario
has impairments (after everything else, so it changes no other number);
the streams depend on nothing else, so a team packed in a sweep draws
exactly what its single run draws. No gain is checked here: that is the
certificate (:mod:`consensus_mj.model.certify`) and the gate
(:mod:`consensus_mj.sim.proof`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.memo import IdentityMemo
from ..model.reference import Reference
from ..model.topology import Graph, Schedule, random_spanning_graph
from .scenario import ScenarioError
from ..model.wind import Component, Gusts, Steps, draw_turbulence
from .schema import GustTable, Scenario, TurbulenceTable, UniformTable

__all__ = ["Setup", "realize"]

# The seed-independent parts of a realization, by the identity of the tables
# they are made of (a sweep's points share them: ``Scenario.with_seed``): one
# set of explicit graphs, one schedule and one mode sequence per distinct
# topology, so the points of a sweep share them (and with them the compiled
# loop and its certificate) instead of building equal copies.
_GRAPHS: IdentityMemo[tuple[Graph, ...]] = IdentityMemo()
_SCHEDULES: IdentityMemo[Schedule] = IdentityMemo()
_MODES: IdentityMemo[np.ndarray] = IdentityMemo()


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
    winds : tuple of Component
        The ``[[disturbance.extra]]`` winds, realized (turbulence fields drawn last, so that a
        scenario without them draws exactly what it always did).
    impairment_seed : int
        Seeds the position-noise and message-loss streams (module docstring).
    """

    scenario: Scenario
    graphs: tuple[Graph, ...]
    schedule: Schedule
    initial_positions: np.ndarray
    reference: Reference
    winds: tuple = ()  # the realized [[disturbance.extra]] components (model/wind.py), in file order
    impairment_seed: int = 0

    def modes(self) -> np.ndarray:
        """Topology mode at each control sample, shape (K + 1,) (read-only: shared by the set-ups of one schedule)."""
        s = self.scenario
        n, h = s.n_control_steps() + 1, float(s.controller.control_period)

        def make() -> np.ndarray:
            modes = self.schedule.modes_at_samples(n, h)
            modes.setflags(write=False)
            return modes

        return _MODES.get((self.schedule,), (n, h), make)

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
    if s.topology.generate is not None:  # drawn from the seed's generator, first
        graphs = _build_graphs(s, rng)
    else:  # explicit graphs draw nothing: one tuple per topology table
        graphs = _GRAPHS.get((s.topology,), (s.agents, s.source), lambda: _build_graphs(s, rng))
    initial = s.initial.positions
    if isinstance(initial, UniformTable):
        positions = rng.uniform(initial.low, initial.high, size=(s.agents, s.n_axes))
    else:
        positions = np.array(initial, copy=True)
    axes = [s.reference.axis(a) for a in s.axes]
    offsets = np.array([rng.uniform(r.offset.low, r.offset.high) if isinstance(r.offset, UniformTable) else r.offset
                        for r in axes])
    n_sines = max((len(r.sines) for r in axes), default=0)
    table = np.zeros((3, s.n_axes, n_sines))
    for a, r in enumerate(axes):
        for j, term in enumerate(r.sines):
            table[:, a, j] = (term.amplitude, term.frequency, term.phase)
    reference = Reference(offset=offsets, velocity=np.array([r.velocity for r in axes]),
                          amplitude=table[0], frequency=table[1], phase=table[2])
    positions.setflags(write=False)
    winds = _build_winds(s, rng)
    impairment_seed = int(rng.integers(0, 2**63 - 1))  # after the winds: a scenario without either draws what it did
    names = tuple(g.name for g in graphs)  # all the schedule reads of the graphs
    schedule = _SCHEDULES.get((s.topology,), (names, float(s.duration)), lambda: _build_schedule(s, graphs))
    return Setup(scenario=s, graphs=graphs, schedule=schedule, initial_positions=positions, reference=reference,
                 winds=winds, impairment_seed=impairment_seed)


def _build_winds(s: Scenario, rng: np.random.Generator) -> tuple[Component, ...]:
    """The ``[[disturbance.extra]]`` components, realized in file order (turbulence draws its modes from ``rng``).

    They blow whether or not ``disturbance.enabled``: that switches the exosystem's wind (4) off, not these.
    """
    out: list[Component] = []
    for c in s.disturbance.extra:
        if isinstance(c, TurbulenceTable):
            assert c.direction is not None  # settled by checks
            out.append(draw_turbulence(rng, axes=s.n_axes, intensity=c.intensity, length_scale=c.length_scale,
                                       velocity=c.mean_speed * np.asarray(c.direction), along=np.asarray(c.direction)))
        elif isinstance(c, GustTable):
            assert c.direction is not None
            out.append(Gusts(float(c.amplitude), float(c.duration), np.array(c.times, dtype=float), np.asarray(c.direction)))
        else:
            out.append(Steps(np.array(c.times, dtype=float), np.asarray(c.values, dtype=float)))
    return tuple(out)


def _build_graphs(s: Scenario, rng: np.random.Generator) -> tuple[Graph, ...]:
    topo = s.topology
    if topo.generate is not None:
        gen = topo.generate
        roots = rng.integers(0, s.agents, size=gen.modes)
        return tuple(
            random_spanning_graph(s.agents, rng, extra_edges=int(gen.extra_edges or 0), root=int(root),
                                  pin_gain=gen.pin_gain, n_pinned=gen.pinned, name=f"g{i + 1}")
            for i, root in enumerate(roots)
        )
    graphs = []
    for g, spec in enumerate(topo.graphs or ()):
        edges = np.array(spec.edges, dtype=float).reshape(-1, 3)
        pinning = np.zeros(s.agents)
        for agent, gain in spec.pinned:
            pinning[agent - 1] = gain
        graph = Graph(n_agents=s.agents, receivers=edges[:, 0].astype(np.int64) - 1, senders=edges[:, 1].astype(np.int64) - 1,
                      weights=edges[:, 2], pinning=pinning, name=str(spec.name))
        missing = graph.unreachable()
        if missing.size:
            listed = ", ".join(str(i + 1) for i in missing[:10]) + (" ..." if missing.size > 10 else "")
            raise ScenarioError(
                f"{s.source}: topology.graphs[{g}]: agent(s) {listed} cannot be reached from the leader "
                "(Lemma 2 needs a path from a pinned agent to every agent)", where=s.source, key=f"topology.graphs[{g}]")
        graphs.append(graph)
    return tuple(graphs)


def _build_schedule(s: Scenario, graphs: tuple[Graph, ...]) -> Schedule:
    topo = s.topology
    if topo.sequence:
        names = [g.name for g in graphs]
        return Schedule(switch_times=np.array(topo.switch_times), sequence=np.array([names.index(n) for n in topo.sequence],
                                                                                     dtype=np.int64))
    if topo.period is not None and len(graphs) > 1:
        return Schedule.cycle(len(graphs), topo.period, s.duration)
    return Schedule.fixed()
