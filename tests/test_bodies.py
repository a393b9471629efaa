"""Robots that occupy space: the formation's error identity, the safety filter against the physics, the verdict's scope."""

import json

import numpy as np
import pytest

from consensus_mj import load_scenario, simulate
from consensus_mj.core.enums import Element
from consensus_mj.sim.pipeline import execute, prepare
from consensus_mj.spec.scenario import ScenarioError

from conftest import ROOT, run_cli

SQUARE = [[-0.6, -0.6], [0.6, -0.6], [0.6, 0.6], [-0.6, 0.6]]


START = [[0.4, 1.2], [4.0, 2.9], [0.5, 2.2], [2.4, 4.1]]


def _paper(**values):
    """The paper case (4 agents, switching graphs, exosystem wind) on the ideal plant, 8 s, fixed start, with ``values`` set."""
    base = {"plant.kind": "ideal", "duration": 8.0, "transient": 4.0, "initial.positions": START,
            "reference.x.offset": 1.5, "reference.y.offset": 2.5}
    return load_scenario("paper-case2-dobc").with_values({**base, **values})


@pytest.mark.parametrize("law", ["dobc", "law7", "eso", "pi"])
@pytest.mark.parametrize("rate", [0.0, 0.4])
def test_the_formation_frame_error_equals_the_error_without_formation_on_the_ideal_plant(law, rate):
    # x_i - delta_i(t) - x0 of a formation run is the tracking error of the same run without formation (to 1e-12):
    # the law runs on formation-frame positions and the offsets' hold mean is fed forward (docs/safety.md).
    # The same run in the formation frame: each robot starts at its place, offset from where the plain run's starts.
    plain = simulate(_paper(**{"controller.law": law}), seed=3)
    start = (np.array(START) + np.array(SQUARE)).tolist()
    formed = simulate(_paper(**{"controller.law": law, "formation.offsets": SQUARE, "formation.rotation_rate": rate,
                                "safety.enabled": False, "initial.positions": start}), seed=3)
    assert formed.target is not None and plain.target is None
    error_formed = formed.x - formed.target
    error_plain = plain.x - plain.x_ref[:, None, :]
    assert np.max(np.abs(error_formed - error_plain)) < 1e-12 * max(1.0, float(np.max(np.abs(formed.x))))
    assert formed.metrics.formation.rms_after_transient == pytest.approx(plain.metrics.tracking.rms_after_transient,
                                                                       rel=1e-9)


def test_on_mujoco_the_formation_frame_error_matches_to_the_servo_models_accuracy():
    # The servo lag sees the offsets' acceleration: the difference is of the order of (m / kv) |delta''| (5 ms x 0.16 m/s^2).
    s = _paper(**{"plant.kind": "mujoco"})
    plain = simulate(s, seed=3)
    start = (np.array(START) + np.array(SQUARE)).tolist()
    formed = simulate(s.with_values({"formation.offsets": SQUARE, "formation.rotation_rate": 0.4, "safety.enabled": False,
                                     "plant.contacts": False, "initial.positions": start}), seed=3)
    difference = (formed.x - formed.target) - (plain.x - plain.x_ref[:, None, :])
    assert np.max(np.abs(difference)) < 2e-3
    assert np.max(np.abs(difference)) > 0.0  # the formation is not a no-op on MuJoCo: the servo has a lag


def test_a_formation_closer_than_the_safety_distance_is_refused_naming_the_pair():
    with pytest.raises(ScenarioError) as caught:
        _paper(**{"formation.offsets": [[0, 0], [0.2, 0], [1, 1], [2, 2]]})
    message = str(caught.value)
    assert "formation.offsets" in message and "agents 1 and 2" in message and "0.35 m" in message
    assert "\n" not in message


def _swap(filter_on: bool, seed: int = 1):
    s = load_scenario("formation-swap").with_values({"safety.enabled": filter_on})
    return execute(prepare(s, seed=seed))


@pytest.mark.slow
def test_the_filter_keeps_every_pair_apart_at_every_physics_step_and_without_it_the_robots_collide():
    on = _swap(True)
    off = _swap(False)
    s_on, s_off = on.metrics.safety, off.metrics.safety
    # With the filter, the claim is checked at every physics step; without it, contacts at every control sample.
    assert s_on.measured_at == "physics steps" and s_off.measured_at == "control samples"
    assert s_off.contact_source == "mujoco contacts"
    # The claim: no two centres closer than safety.radius (0.35 m) at any physics step, so no contact.
    assert s_on.min_clearance + 2 * s_on.footprint_radius >= s_on.radius
    assert s_on.contact_periods == 0 and s_on.filter_active_periods > 0 and s_on.infeasible_steps == 0
    # Without the filter the head-on swaps touch: MuJoCo's contact list says so, and the verdict names it.
    assert s_off.contact_periods > 0 and s_off.min_clearance < 0.0
    acted = {a.element for a in off.metrics.verdict.acted}
    assert Element.CONTACT_FORCES.value in acted
    assert off.metrics.verdict.claim == "proven (covered loop; left by the run)"
    assert any(e.text.startswith("warning: contact: robots") for e in off.events)
    assert Element.SAFETY_FILTER.value in {a.element for a in on.metrics.verdict.acted}


def test_every_run_reports_clearance_and_what_its_verdict_covers():
    result = simulate(_paper(), seed=2)
    v = result.metrics.verdict
    assert v.coverage == "exact" and v.claim == "proven" and v.acted == []
    assert [u["element"] for u in v.uncovered] == [Element.ABSTRACT_AGENTS.value]
    sf = result.metrics.safety
    assert sf.measured_at == "control samples" and sf.min_clearance is not None and not sf.filter_enabled
    # The paper's agents all converge onto the leader: their shells overlap by design (abstract agents).
    assert sf.min_clearance < 0 and sf.contact_periods > 0


def test_analyze_names_coverage_and_uncovered_elements_in_json(tmp_path):
    out = run_cli("analyze", "diffdrive-team", "--json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    verdict = json.loads(out.stdout)["verdict"]
    assert verdict["coverage"] == "not covered"
    elements = [u["element"] for u in verdict["uncovered"]]
    assert elements == [Element.ROBOT_DYNAMICS.value, Element.DRIVE_LIMITS.value, Element.ABSTRACT_AGENTS.value]


def test_the_paper_scenarios_keep_their_abstract_agents_explicitly():
    for name in ("paper-case1", "paper-case2-dobc", "paper-case2-open", "paper-case2-network"):
        text = (ROOT / "scenarios" / f"{name}.toml").read_text()
        assert "contacts = false" in text
        assert load_scenario(name).plant.contacts is False
