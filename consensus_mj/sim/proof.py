"""The proof stage: compile the loop a run executes, certify it, gate it.

:func:`compile_loop` builds the one :class:`~consensus_mj.model.closedloop.CompiledLoop`
of a run from its set-up, the plant kind and the law (the controllers
execute its map); :func:`prove` certifies it
(:func:`~consensus_mj.model.certify.certify`, memoized by content); :func:`gate`
refuses an unproven law unless allowed. The verdict and the refusal are
rendered here from the typed facts.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core.enums import Coverage, Element, LawKind, PlantKind, Robot, ScheduleKind
from ..core.errors import BadInput
from ..core.memo import IdentityMemo
from ..model.certificate import Basis, Certificate, GainBound, NetworkFacts, ProblemKind, Uncovered
from ..model.certify import certify
from ..model.closedloop import CompiledLoop, PlantModel
from ..model.formation import closest_places
from ..model.analysis import place_observer
from ..model.law import LawSpec
from ..model.network import Impairments
from ..model.safety import SafetyDesign, design, exosystem_bound
from ..spec.checks import footprint
from ..spec.schema import FORCE_LIMIT_SPEED, Scenario
from ..spec.setup import Setup
from .eigenstore import ensure_eigenvalues
from .userlaw import load_user_law

__all__ = ["network_limit_text", "LAW_NAMES", "LAW_TITLES", "Unproven", "law_kind", "law_spec", "plant_model", "impairments",
           "compile_loop", "evaluation_window", "prove", "gate", "verdict_text", "continuous_text", "uncovered_elements",
           "safety_design", "wind_bound", "coverage_text", "refusal_text", "fmt_bound", "network_text"]


class Unproven(BadInput):
    """The gate refuses a law its certificate does not prove (one line: file, key, reason)."""

    def __init__(self, message: str, certificate: Certificate) -> None:
        super().__init__(message)
        self.certificate = certificate


def law_kind(scenario: Scenario, *, dobc: bool = True) -> LawKind:
    """The law a run executes: ``controller.law``, except law (7) for the DOBC with the observer off, and for ``dobc=False``."""
    law = scenario.controller.law
    if not dobc or (law == LawKind.DOBC and not scenario.observer.enabled):
        return LawKind.LAW7
    return law


def law_spec(scenario: Scenario, kind: LawKind) -> LawSpec:
    """The law ``kind`` with the scenario's gains and the observer's own model ``(observer.W, observer.C)``."""
    c, o = scenario.controller, scenario.observer
    assert o.W is not None and o.C is not None and o.K is not None  # settled by spec.checks.settle
    user = load_user_law(scenario) if kind == LawKind.PYTHON else None
    imp_G = _imp_gain(o.W, o.C, c.requested_imp_poles()) if kind == LawKind.IMP else None
    return LawSpec(kind=kind, gamma=float(c.gamma), h=float(c.control_period), W=o.W, C=o.C, K=o.K,
                   intersample=c.intersample, eso_bandwidth=float(c.eso_bandwidth), ki=float(c.ki), imp_G=imp_G,
                   user=user, user_name=c.object or "" if kind == LawKind.PYTHON else "")


def _imp_gain(W: np.ndarray, C: np.ndarray, poles: np.ndarray | None) -> np.ndarray:
    """The internal model's injection ``G`` with ``eig(W + G C) = controller.imp_poles`` (settled by spec.checks)."""
    assert poles is not None  # settled by spec.checks.settle
    key = (np.ascontiguousarray(W, dtype=float).tobytes(), np.ascontiguousarray(C, dtype=float).tobytes(),
           np.ascontiguousarray(poles, dtype=complex).tobytes(), W.shape[0])
    found = _IMP_GAINS.get(key)
    if found is None:
        if len(_IMP_GAINS) >= 256:
            _IMP_GAINS.clear()
        try:
            G = np.asarray(place_observer(W, C, poles), dtype=float)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
            raise BadInput(f"controller.imp_poles: pole placement failed ({' '.join(str(error).split())})") from None
        if not np.all(np.isfinite(G)):
            raise BadInput("controller.imp_poles: pole placement failed (the gain is not finite)")
        G.setflags(write=False)
        found = _IMP_GAINS[key] = G
    return found


_IMP_GAINS: dict[tuple, np.ndarray] = {}


# One plant model and one compiled loop per distinct content, shared by the
# points of a sweep (and with the loop its compiled law, closed loop, content
# key and the controllers' team maps, all cached on it).
_PLANTS: dict[tuple, PlantModel] = {}
_LOOPS: IdentityMemo[CompiledLoop] = IdentityMemo()


def plant_model(scenario: Scenario, kind: PlantKind) -> PlantModel:
    """The plant model the certificate uses: exact for the ideal plant and MuJoCo point masses."""
    p = scenario.plant
    key = (kind, p.robot, p.bundled_robot, float(p.kv), float(p.mass), float(p.timestep), scenario.physics_substeps,
           float(scenario.controller.control_period))
    found = _PLANTS.get(key)
    if found is None:
        if len(_PLANTS) >= 256:
            _PLANTS.clear()
        found = _PLANTS[key] = _plant_model(scenario, kind)
    return found


def _plant_model(scenario: Scenario, kind: PlantKind) -> PlantModel:
    h = float(scenario.controller.control_period)
    if kind == PlantKind.IDEAL:
        return PlantModel.ideal(h)
    p = scenario.plant
    if p.robot == Robot.POINT_MASS:
        return PlantModel.servo(kv=p.kv, mass=p.mass, dt=p.timestep, substeps=scenario.physics_substeps)
    names: dict[Robot | None, str] = {Robot.PLANAR: "planar robot", Robot.DIFF_DRIVE: "differential-drive robot"}
    what = names.get(p.bundled_robot, "user MJCF robot")
    return PlantModel.ideal(h, coverage=Coverage.NOT_COVERED, text=f"not covered: {what} (numbers are the ideal plant's)")


def impairments(scenario: Scenario) -> Impairments:
    """``[network]`` and ``[sensing]`` as the loop's :class:`~consensus_mj.model.network.Impairments`."""
    return Impairments(delay=scenario.network.delay, loss=scenario.network.loss, noise=scenario.sensing.position_noise)


def compile_loop(setup: Setup, *, plant: PlantKind, law: LawKind) -> CompiledLoop:
    """The loop a run of ``setup`` executes with ``law`` on ``plant`` (its network and sensing included)."""
    s = setup.scenario
    spec, model, modes, network = law_spec(s, law), plant_model(s, plant), setup.modes(), impairments(s)
    return _LOOPS.get((model, setup.graphs, modes), (spec.key(), setup.schedule.period, network),
                      lambda: CompiledLoop(spec=spec, plant=model, graphs=setup.graphs, modes=modes,
                                           period=setup.schedule.period, network=network))


def evaluation_window(scenario: Scenario) -> tuple[int, int]:
    """The samples ``(first, last)`` of the evaluation window (``t_k >= transient``, as the metrics take them)."""
    assert scenario.transient is not None  # settled by spec.checks.settle
    h = float(scenario.controller.control_period)
    return int(math.ceil((scenario.transient - 1e-9) / h)), scenario.n_control_steps()


def prove(setup: Setup, loop: CompiledLoop, *, full: bool = False, network_scan: bool = False) -> Certificate:
    """The certificate of ``loop`` for the set-up's scenario (its initial spread for the transient prediction).

    ``full`` and ``network_scan`` as for :func:`~consensus_mj.model.certify.certify`.
    """
    ensure_eigenvalues(setup.graphs)
    s = setup.scenario
    delta0 = np.asarray(setup.initial_positions) - setup.reference.position(0.0)[None, :]
    v_error = -np.asarray(setup.reference.velocity_at(0.0))  # the robots and the estimates start at rest
    certificate = certify(loop, name=str(s.name), axes=tuple(s.axes), requested_poles=s.observer.requested_poles(),
                          full=full, delta0=delta0, v_error=v_error, window=evaluation_window(s), network_scan=network_scan)
    design = safety_design(setup, loop.plant) if s.safety.enabled else None
    verdict = replace(certificate.verdict, coverage=loop.plant.coverage,
                      uncovered=uncovered_elements(s, plant=s.plant.kind, design=design))
    return replace(certificate, verdict=verdict, safety=design)


def wind_bound(setup: Setup) -> float:
    """A bound on ``|d_i(t)|`` [m/s] of the scenario's wind: the exosystem's modal amplitudes plus each extra wind's peak.

    Turbulence is Gaussian: its bound is ``noise_sigmas`` standard deviations per axis.
    """
    s = setup.scenario
    if s.safety.disturbance_bound is not None:
        return float(s.safety.disturbance_bound)
    if not s.disturbance.enabled:
        return 0.0
    assert s.disturbance.C is not None and isinstance(s.disturbance.xi0, np.ndarray)  # settled by spec.checks.settle
    bound = exosystem_bound(s.disturbance.W, s.disturbance.C, s.disturbance.xi0)
    root = math.sqrt(s.n_axes)
    for wind in s.disturbance.extra:
        if wind.kind == "turbulence":
            bound += s.safety.noise_sigmas * wind.intensity * root
        elif wind.kind == "gust":
            times = np.sort(np.asarray(wind.times, dtype=float))
            overlap = int(np.max(np.searchsorted(times, times + wind.duration) - np.arange(len(times))))
            bound += abs(wind.amplitude) * overlap
        else:
            bound += float(np.sqrt((np.asarray(wind.values) ** 2).sum(axis=1)).max())
    return bound


def safety_design(setup: Setup, model: PlantModel) -> SafetyDesign:
    """The safety filter's constants for this run (:mod:`consensus_mj.model.safety`)."""
    s = setup.scenario
    assert s.safety.radius is not None  # settled by spec.checks
    servo = s.plant.kind == PlantKind.MUJOCO and s.plant.robot in (Robot.POINT_MASS, Robot.PLANAR)
    h = float(s.controller.control_period)
    speed = np.abs(setup.reference.sampled(h, s.n_control_steps() + 2)[1])
    leader_speed = float(np.sqrt((speed**2).sum(axis=1)).max())
    return design(radius=float(s.safety.radius), footprint=footprint(s), gain=s.safety.gain, max_speed=s.safety.max_speed,
                  sensing_radius=s.safety.sensing_radius, delta=wind_bound(setup), noise=s.sensing.position_noise,
                  noise_sigmas=s.safety.noise_sigmas, axes=s.n_axes, servo_tau=s.plant.mass / s.plant.kv if servo else 0.0,
                  leader_speed=leader_speed)


def uncovered_elements(s: Scenario, *, plant: PlantKind, design: SafetyDesign | None) -> tuple[Uncovered, ...]:
    """What may act in a run of ``s`` that its certificate does not model (``verdict.uncovered``)."""
    found: list[Uncovered] = []
    robot = s.plant.bundled_robot
    if plant == PlantKind.MUJOCO:
        if robot == Robot.POINT_MASS:
            found.append(Uncovered(Element.SERVO_LIMIT, f"the servo's force limit (kv x {FORCE_LIMIT_SPEED:g} m/s)"))
        else:
            names = {Robot.PLANAR: "planar robot", Robot.DIFF_DRIVE: "differential-drive robot"}
            what = names[robot] if robot in names else "user MJCF robot"
            found.append(Uncovered(Element.ROBOT_DYNAMICS, f"{what}: certified as the ideal plant's kinematics"))
        if robot == Robot.DIFF_DRIVE:
            found.append(Uncovered(Element.DRIVE_LIMITS, "wheel torque, wheel-speed and yaw-rate limits"))
        if s.plant.contacts and s.agents > 1:
            found.append(Uncovered(Element.CONTACT_FORCES, "robot-robot contact forces"))
    if s.agents > 1 and (plant == PlantKind.IDEAL or not s.plant.contacts):
        why = "the ideal plant" if plant == PlantKind.IDEAL else "plant.contacts = false"
        found.append(Uncovered(Element.ABSTRACT_AGENTS, f"the robots pass through each other ({why}): agents may overlap"))
    if design is not None:
        found.append(Uncovered(Element.SAFETY_FILTER, _filter_text(s, design)))
    return tuple(found)


def _filter_text(s: Scenario, design: SafetyDesign) -> str:
    """What the filter guarantees and when it leaves the certified loop alone."""
    sensing = "" if design.sensing_covers else (
        f"; NOT guaranteed: safety.sensing_radius {design.sensing_radius:g} m < the {design.active_distance + design.eta:.3g} m "
        "at which a pair's constraint can bind")
    text = (f"the safety filter, while it changes a command (it keeps every pair of centres >= {design.radius:.3g} m at every "
            f"instant for |d| <= {design.delta:.3g} m/s{sensing})")
    if s.formation.offsets is not None:
        closest, _, _ = closest_places(s.formation.offsets)
        inactive = design.inactive_distance(s.safety.max_speed * math.sqrt(s.n_axes))
        text += (f"; at the formation it is inactive (places >= {closest:.3g} m apart >= {inactive:.3g} m)" if closest >= inactive
                 else f"; it may act at the formation (places {closest:.3g} m apart < {inactive:.3g} m): asymptotic claims "
                      "hold only while it does not")
    return text


def gate(certificate: Certificate, scenario: Scenario, *, allow_unproven: bool) -> None:
    """Refuse an unproven certificate unless ``allow_unproven``.

    Raises
    ------
    Unproven
        With the one-line reason (``file: key: ...``).
    """
    if not certificate.proven and not allow_unproven:
        raise Unproven(refusal_text(certificate, scenario), certificate)


# ---------------------------------------------------------------- rendering --


def fmt_bound(bound: GainBound | float | None) -> str:
    """A bound as printed: a number, ``inf``, or ``n/a (reason)``."""
    if isinstance(bound, GainBound):
        if bound.first_crossing is None:
            return f"n/a ({bound.omitted.value})" if bound.omitted else "n/a"
        text = fmt_bound(bound.first_crossing)
        if bound.stable_pockets:
            text += " (stable again in " + ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in bound.stable_pockets) + ")"
        return text
    if bound is None:
        return "n/a"
    return "inf" if bound == math.inf else f"{bound:.4g}"


# How each law is named in reports, summaries, recordings and figures.
# Short names for one-line summaries and tables.
LAW_NAMES = {LawKind.DOBC: "DOBC", LawKind.LAW7: "law (7)", LawKind.ESO: "ESO", LawKind.PI: "PI",
             LawKind.IMP: "IMP", LawKind.PYTHON: "user law"}
LAW_TITLES = {LawKind.DOBC: "DOBC (26) + observer (21)", LawKind.LAW7: "law (7), no observer",
              LawKind.ESO: "law (7) + extended-state observer",
              LawKind.PI: "law (7) + integral action (law (7) at gamma + ki)",
              LawKind.IMP: "law (7) + distributed internal model", LawKind.PYTHON: "user law (python)"}


def _law_text(certificate: Certificate) -> str:
    return LAW_TITLES.get(certificate.law, str(certificate.law))


def _where(certificate: Certificate) -> str:
    sd = certificate.sampled
    return (f"{_law_text(certificate)}, control_period {sd.control_period:g} s, intersample {sd.intersample.value!r}, "
            f"plant {sd.plant}")


def verdict_text(certificate: Certificate) -> str:
    """One line: what the verdict rests on, or what fails; the continuous conditions as information."""
    c, sd = certificate, certificate.sampled
    continuous = continuous_text(c)
    if not c.proven:
        problems = "; ".join(_problem_text(c, p.kind) for p in c.verdict.problems)
        return f"UNPROVEN: {problems} [{_where(c)}]; {continuous}"
    growth = sd.schedule_growth_rate_per_s if sd.schedule_growth_rate_per_s is not None else math.nan
    if c.verdict.basis == Basis.DWELL_TIME:
        basis = (f"every mode's sampled map Schur stable (max rho {max(sd.spectral_radius_per_mode):.6g}) and the shortest "
                 f"dwell {c.switching.min_dwell_in_run_s:g} s >= the dwell-time certificate {c.switching.dwell_time_s:g} s")
    elif c.verdict.basis == Basis.SINGLE_MODE:
        basis = f"the one mode's sampled map is Schur stable (growth {growth:.4g}/s), gamma = {c.gamma:g} < {fmt_bound(sd.gamma_bound_per_mode)} (first crossing)"
    else:
        basis = f"the sampled loop is stable over its schedule (growth {growth:.4g}/s)"
        if sd.gamma_bound_schedule.first_crossing is not None:
            basis += f", gamma = {c.gamma:g} < {fmt_bound(sd.gamma_bound_schedule)} (schedule bound)"
        alone = c.unstable_alone()
        if alone:
            basis += ", although mode " + ", ".join(repr(m.name) for m in alone) + " alone is not Schur stable"
    tail = ", W + K C Hurwitz" if c.observer is not None else ""
    net = network_text(c)
    return f"proven: {basis} [{_where(c)}]{tail}{'; ' + net if net else ''}; {continuous}; {coverage_text(c)}"


COVERAGE_TEXT = {Coverage.EXACT: "the exact sampled loop (ideal plant)",
                 Coverage.SERVO: "the sampled loop with MuJoCo's velocity servo at the physics step",
                 Coverage.NOT_COVERED: "the ideal plant's kinematics only"}


def coverage_text(c: Certificate) -> str:
    """What the verdict covers and what it does not: ``covers ...; not covered: ...``."""
    parts = f"covers {COVERAGE_TEXT[c.verdict.coverage]}"
    if c.verdict.uncovered:
        parts += "; not covered: " + "; ".join(u.text for u in c.verdict.uncovered)
    return parts


def continuous_text(c: Certificate) -> str:
    """The paper's continuous condition, for the law it is about: law (7)'s (10) at the law's own law (7) gain."""
    bound, gain = c.continuous.theorem4_bound_exact, c.continuous.law7_gain
    if gain is None:
        return (f"continuous (paper): Theorem 4's bound (10) is law (7)'s and says nothing about {_law_text(c)} "
                "(its continuous loop is not law (7)'s: the sampled certificate alone speaks for it)")
    what = "gamma" if gain == c.gamma else f"gamma + ki = {gain:g}"
    where = "" if gain == c.gamma else " (the PI is law (7) at gamma + ki)"
    return (f"continuous (paper): {what} {'<' if gain < bound else '>='} {fmt_bound(bound)} (exact bound (10)) "
            f"{'in every mode used' if gain < bound else 'in some mode used'}{where} (information)")


def network_text(c: Certificate) -> str:
    """What the network facts say for this run's delay and loss ("" without impairments of the messages)."""
    n = c.network
    if n is None or (n.delay_steps == 0 and n.loss_rate == 0.0):
        return ""
    parts = []
    if n.delay_steps:
        margin = "n/a" if n.delay_margin_steps is None else str(n.delay_margin_steps)
        if n.delay_covered and not n.delay_scanned and n.delay_margin_steps == n.delay_scan_limit_steps:
            parts.append(f"delay {n.delay_steps} step(s), every delay 0-{n.delay_steps} stable")  # the gate's scan: no margin yet
        else:
            parts.append(f"delay {n.delay_steps} step(s) {'<=' if n.delay_covered else '>'} margin {margin}")
    if n.loss_rate:
        critical = ("every scanned rate up to it stable" if n.critical_loss_rate is None and n.loss_covered
                    else f"critical rate {fmt_bound(n.critical_loss_rate)}")
        parts.append(f"loss {n.loss_rate:.12g} ({critical})")
    if n.growth_rate_per_s is not None:
        parts.append(f"{'mean-square ' if n.mean_square else ''}growth {n.growth_rate_per_s:.4g}/s")
    return "network: " + ", ".join(parts)


def _problem_text(c: Certificate, kind: ProblemKind) -> str:
    sd = c.sampled
    if kind == ProblemKind.UNREACHABLE:
        return "some agent is not reachable from the leader"
    if kind == ProblemKind.OBSERVER:
        return "W + K C is not Hurwitz"
    if kind == ProblemKind.LAW_NOT_COVERED:
        return "the user's law ('python') declares no linear map: its loop is not covered"
    if kind in (ProblemKind.DELAY, ProblemKind.LOSS, ProblemKind.NETWORK_NOT_CERTIFIED):
        return _network_problem(c, kind)
    growth = sd.schedule_growth_rate_per_s
    if kind == ProblemKind.NOT_CERTIFIED:
        return (f"gamma = {c.gamma:g}: every mode is Schur stable but the switched loop is not certified "
                f"({c.agents} agents: the schedule product is {sd.growth_omitted.value if sd.growth_omitted else 'not formed'}, "
                f"dwell-time certificate {fmt_bound(c.switching.dwell_time_s)} s against a shortest dwell of "
                f"{fmt_bound(c.switching.min_dwell_in_run_s)} s)")
    rate = f"growth {growth:.4g}/s" if growth is not None else f"max per-mode rho {max(sd.spectral_radius_per_mode):.6g}"
    return f"gamma = {c.gamma:g}: the sampled loop is unstable for its schedule ({rate})"


def _network_problem(c: Certificate, kind: ProblemKind) -> str:
    n = c.network
    assert n is not None  # network problems come with the network facts
    if kind == ProblemKind.NETWORK_NOT_CERTIFIED:
        return (f"the loop with its network (delay {n.delay_steps}, loss {n.loss_rate:.12g}) is above the size limit of the "
                f"network certificates{network_limit_text(n)} (docs/network.md)")
    if kind == ProblemKind.DELAY:
        pockets = "".join(f"; stable again for {a}-{b}" for a, b in n.stable_delays_beyond_margin[:3])
        return (f"delay {n.delay_steps} step(s) is beyond the delay margin {n.delay_margin_steps} "
                f"(the loop is unstable at {n.delay_margin_steps + 1}{pockets})" if n.delay_margin_steps is not None else "")
    return (f"loss {n.loss_rate:.12g} is not below the critical loss rate {fmt_bound(n.critical_loss_rate)} "
            f"(at delay {n.delay_steps}: the loop is not mean-square stable there)")


def network_limit_text(n: NetworkFacts) -> str:
    """``: ...`` naming the limit the network certificates hit and what lifts it ("" when the sizes are unknown)."""
    if n.size_rows is None or n.size_limit_rows is None or n.delay_limit_steps is None:
        return ""
    what = "its second moment (loss)" if n.mean_square else "the delayed loop"
    text = f": {what} has {n.size_rows} rows (agents x (state + delay)), the limit is {n.size_limit_rows}"
    if n.delay_limit_steps >= 0:
        text += f"; at this loss the certificates reach delays up to {n.delay_limit_steps} step(s)"
    if n.mean_square and n.lossless_delay_limit_steps is not None:
        text += (f"; loss 0 lifts the limit to {n.lossless_delay_limit_steps} step(s) (the delay certificate "
                 "needs no second moment)")
    return text


def refusal_text(certificate: Certificate, scenario: Scenario) -> str:
    """The gate's one line: ``file: key: reason (pass --allow-unproven to run it anyway)``."""
    c, tail = certificate, " (pass --allow-unproven to run it anyway)"
    problem = c.verdict.problems[0]
    if problem.kind == ProblemKind.OBSERVER and c.observer is not None:
        poles = np.round(c.observer.poles, 4).tolist()
        return f"{scenario.source}: {problem.key}: W + K C is not Hurwitz (poles {poles}), Lemma 7 fails" + tail
    if problem.kind == ProblemKind.UNREACHABLE:
        return f"{scenario.source}: topology: some agent cannot be reached from the leader (Lemma 2)" + tail
    if problem.kind == ProblemKind.LAW_NOT_COVERED:
        return (f"{scenario.source}: controller.object: {scenario.controller.object} declares no linear map "
                "(linear_map(spec)), so its loop is not covered: nothing is proven" + tail)
    if problem.kind in (ProblemKind.DELAY, ProblemKind.LOSS, ProblemKind.NETWORK_NOT_CERTIFIED):
        return f"{scenario.source}: {problem.key}: {_network_problem(c, problem.kind)}" + tail
    sd = c.sampled
    switching = sd.schedule != ScheduleKind.SINGLE and sd.gamma_bound_schedule.first_crossing is not None
    bound = sd.gamma_bound_schedule if switching else sd.gamma_bound_per_mode
    which = "schedule" if switching else "per-mode"
    if problem.kind == ProblemKind.UNSTABLE and bound.first_crossing is not None and not c.gamma < bound.first_crossing:
        return (f"{scenario.source}: controller.gamma: {c.gamma:g} is not below the sampled-data {which} bound "
                f"{fmt_bound(bound)} ({_where(c)})" + tail)
    return f"{scenario.source}: controller.gamma: {_problem_text(c, problem.kind)} ({_where(c)})" + tail
