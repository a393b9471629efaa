"""The MuJoCo plant: models, servo, wind, physics against theory, determinism."""

import json
import re

import mujoco
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm

from consensus_mj import load_scenario, simulate
from consensus_mj.cli import main
from consensus_mj.sim.pipeline import apply_overrides, execute, make_plant, prepare
from consensus_mj.resources import models_dir, scenarios_dir
from consensus_mj.plants.mujoco import MujocoPlant, build_team_xml
from consensus_mj.spec.scenario import ScenarioError

BUNDLED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))
NAMED_TYPES = [
    mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE,
    mujoco.mjtObj.mjOBJ_CAMERA, mujoco.mjtObj.mjOBJ_LIGHT, mujoco.mjtObj.mjOBJ_MATERIAL, mujoco.mjtObj.mjOBJ_TEXTURE,
    mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_SENSOR, mujoco.mjtObj.mjOBJ_MESH,
]
COUNTS = {"mjOBJ_BODY": "nbody", "mjOBJ_JOINT": "njnt", "mjOBJ_GEOM": "ngeom", "mjOBJ_SITE": "nsite", "mjOBJ_CAMERA": "ncam",
          "mjOBJ_LIGHT": "nlight", "mjOBJ_MATERIAL": "nmat", "mjOBJ_TEXTURE": "ntex", "mjOBJ_ACTUATOR": "nu",
          "mjOBJ_SENSOR": "nsensor", "mjOBJ_MESH": "nmesh"}


def unnamed_elements(model: mujoco.MjModel) -> list[str]:
    missing = []
    for kind in NAMED_TYPES:
        for i in range(getattr(model, COUNTS[kind.name])):
            if kind == mujoco.mjtObj.mjOBJ_BODY and i == 0:
                continue  # the world body
            if not mujoco.mj_id2name(model, kind, i):
                missing.append(f"{kind.name}[{i}]")
    return missing


@pytest.mark.parametrize("name", sorted(p.name for p in models_dir().glob("*.xml")))
def test_model_files_compile_with_every_element_named(name):
    model = mujoco.MjModel.from_xml_path(str(models_dir() / name))
    assert unnamed_elements(model) == []


def test_unnamed_check_catches_an_unnamed_geom():
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='sphere' size='1'/></worldbody></mujoco>")
    assert unnamed_elements(model) == ["mjOBJ_GEOM[0]"]


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "swarm-1000" else n for n in BUNDLED])
def test_bundled_scenario_builds_and_steps_one_second(name):
    prepared = prepare(name, duration=1.0, plant="mujoco")
    scenario = prepared.scenario
    plant = make_plant(prepared)
    assert isinstance(plant, MujocoPlant)
    assert unnamed_elements(plant.model) == []
    assert plant.model.nu == scenario.agents * (3 if scenario.plant.robot == "planar" else 2)
    result = execute(prepared, plant=plant)
    assert result.status == "ok", result.events
    assert plant.warning() is None and np.all(plant.data.warning.number == 0)
    assert np.all(np.isfinite(plant.data.qpos)) and np.all(np.isfinite(plant.data.qvel))
    assert plant.physics_steps == 500 and result.metrics.control_steps == 100
    np.testing.assert_allclose(plant.data.time, 1.0, atol=plant.dt / 2)


def test_team_of_1000_builds_and_names_agents():
    xml = build_team_xml(robot="point_mass", positions=np.random.default_rng(0).uniform(-10, 10, (1000, 2)),
                         kv=200.0, mass=1.0, timestep=0.002, contacts=False)
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.nbody == 1002 and model.nu == 2000
    assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, 1999) == "agent_1000_vy"
    assert unnamed_elements(model) == []


def test_control_period_must_be_a_multiple_of_the_timestep():
    scenario = load_scenario("paper-case2-dobc")
    with pytest.raises(ScenarioError, match=r"^paper-case2-dobc.toml: controller.control_period: expected an integer multiple of plant.timestep = 0.003 s, got 0.01 s"):
        scenario.with_values({"plant.kind": "mujoco", "plant.timestep": 0.003})
    # The ideal plant has no physics step: the same timestep is not checked there.
    assert scenario.with_values({"plant.kind": "ideal", "plant.timestep": 0.003}).plant.timestep == 0.003


def _single_robot(kv, mass, dt=0.002):
    xml = build_team_xml(robot="point_mass", positions=np.zeros((1, 2)), kv=kv, mass=mass, timestep=dt, contacts=False)
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


@pytest.mark.parametrize("kv, mass", [(200.0, 1.0), (20.0, 1.0), (50.0, 3.0)])
def test_servo_reaches_u_plus_f_over_kv(kv, mass):
    dt, steps, u, f = 0.002, 400, 0.7, 12.0
    model, data = _single_robot(kv, mass, dt)
    data.ctrl[0] = u
    data.xfrc_applied[1, 0] = f
    mujoco.mj_step(model, data, nstep=steps)
    steady = u + f / kv
    # implicitfast treats the servo damping implicitly: the velocity error
    # shrinks by 1 / (1 + dt kv / m) per step from |0 - steady|.
    tolerance = abs(steady) * (1.0 / (1.0 + dt * kv / mass)) ** steps + 1e-12
    assert abs(data.qvel[0] - steady) <= tolerance
    assert abs(data.qvel[1]) < 1e-12  # nothing leaks onto y
    # One more step obeys the implicit update exactly.
    before = data.qvel[0]
    mujoco.mj_step(model, data)
    expected = (before + dt / mass * (kv * u + f)) / (1.0 + dt * kv / mass)
    assert data.qvel[0] == pytest.approx(expected, rel=1e-12)


def test_wind_force_lands_on_the_right_body_axis_and_time():
    rng = np.random.default_rng(4)
    xi0 = rng.normal(size=(4, 2, 2))  # (agents, axes, m), through the file format
    prepared = prepare(load_scenario("paper-case2-dobc").with_values({"disturbance.xi0": xi0.tolist()}))
    scenario = prepared.scenario
    np.testing.assert_array_equal(scenario.disturbance.xi0, xi0)
    plant = make_plant(prepared)
    plant.reset()
    plant.advance(np.zeros((1, 4, 2)))
    plant.advance(np.zeros((1, 4, 2)))  # now at t_k = 0.02 s
    forces = plant.wind_forces()  # the coming hold [0.02, 0.03): 5 substeps
    W, C, kv, dt = scenario.disturbance.W, scenario.disturbance.C, scenario.plant.kv, scenario.plant.timestep
    t_k = 0.02
    for agent, axis, sub in [(0, 0, 0), (2, 1, 3), (3, 0, 4)]:
        d = lambda t: C @ expm(W * t) @ xi0[agent, axis]  # noqa: E731
        start = t_k + sub * dt
        mean = quad(d, start, start + dt, epsabs=1e-13)[0] / dt
        assert forces[sub, agent, axis] == pytest.approx(kv * mean, rel=1e-9)
    plant.advance(np.zeros((1, 4, 2)))
    applied = plant.data.xfrc_applied
    for agent in range(4):
        body = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, f"agent_{agent + 1}")
        np.testing.assert_allclose(applied[body, :2], forces[-1, agent], rtol=1e-12)
        np.testing.assert_array_equal(applied[body, 2:], 0.0)  # no z force, no torque
    leader = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "leader")
    np.testing.assert_array_equal(applied[[0, leader]], 0.0)
    assert plant.data.time == pytest.approx(0.03, abs=1e-12)


def test_mujoco_approaches_the_ideal_plant_as_kv_over_m_grows():
    base = apply_overrides(load_scenario("paper-case2-dobc"), duration=20.0)
    ideal = simulate(base, plant="ideal")
    gaps = {}
    for ratio in (20.0, 50.0, 200.0):
        plant = {"plant.kind": "mujoco", "plant.kv": ratio, "plant.mass": 1.0, "plant.timestep": 0.002}
        run = simulate(base.with_values(plant), plant="mujoco")
        assert run.status == "ok"
        gaps[ratio] = float(np.sqrt(np.mean((run.x - ideal.x) ** 2)))
    assert gaps[20.0] > gaps[50.0] > gaps[200.0]
    # Roughly like m / kv: the lag term (m / kv) q'' of NOTES.md.
    assert 2.2 < gaps[20.0] / gaps[50.0] < 2.8  # 50 / 20 = 2.5 expected
    assert 3.5 < gaps[50.0] / gaps[200.0] < 4.5  # 200 / 50 = 4 expected


def test_same_seed_gives_bit_identical_mujoco_runs():
    scenario = apply_overrides(load_scenario("paper-case2-dobc"), duration=5.0)
    a, b = simulate(scenario, plant="mujoco"), simulate(scenario, plant="mujoco")
    for key, value in a.arrays().items():
        assert np.array_equal(value, b.arrays()[key]), key
    c = simulate(scenario.with_values({"seed": 2}), plant="mujoco")
    assert not np.array_equal(a.x, c.x)


@pytest.fixture(scope="module")
def paper_mujoco_runs():
    return {name: simulate(name, plant="mujoco") for name in ("paper-case2-open", "paper-case2-dobc")}


def test_dobc_beats_open_loop_on_mujoco(paper_mujoco_runs):
    dobc = paper_mujoco_runs["paper-case2-dobc"].metrics.tracking.rms_after_transient
    open_ = paper_mujoco_runs["paper-case2-open"].metrics.tracking.rms_after_transient
    assert dobc * 5 <= open_, (dobc, open_)


def test_observer_estimates_the_lumped_disturbance_on_mujoco(paper_mujoco_runs):
    run = paper_mujoco_runs["paper-case2-dobc"]
    window = run.t >= 30.0
    # The observer sees q' - u = d - (m / kv) q'': compare with the measured lumped term.
    velocity = np.diff(run.x, axis=0) / np.diff(run.t)[:, None, None]
    lumped = velocity - run.u[:-1]
    err = lumped[window[:-1]] - run.d_hat[:-1][window[:-1]]
    wind_err = run.d[window] - run.d_hat[window]
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(wind_err**2))


@pytest.mark.slow
def test_swarm_100_runs_and_tracks():
    run = simulate("swarm-100", plant="mujoco")
    assert run.status == "ok" and run.x.shape == (6001, 100, 2)
    assert run.metrics.tracking.rms_after_transient < 0.05
    assert run.metrics.tracking.settling_time is not None


def test_default_run_is_mujoco_and_writes_model_xml(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--duration", "2"]) == 0
    out = tmp_path / "runs" / "paper-case2-dobc"
    assert json.loads((out / "metrics.json").read_text())["plant"] == "mujoco"
    model = mujoco.MjModel.from_xml_path(str(out / "model.xml"))
    assert model.nu == 8 and model.opt.timestep == 0.002


def test_divergence_stops_with_exit_3_and_keeps_data(tmp_path):
    text = (scenarios_dir() / "paper-case2-dobc.toml").read_text().replace("gamma = 2.0", "gamma = 60.0")
    path = tmp_path / "wild.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(path), "--allow-unproven", "--out", str(out)]) == 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "diverged"
    assert metrics["events"][0]["text"].startswith("refused without --allow-unproven: UNPROVEN: gamma = 60")
    with np.load(out / "trajectory.npz") as data:
        assert 1 < data["t"].shape[0] < 6001
        assert np.all(np.isfinite(data["x"]))


@pytest.mark.parametrize("name", ["paper-case2-dobc", "planar-team"])
def test_wind_as_qfrc_applied_is_the_same_physics(name):
    scenario = apply_overrides(load_scenario(name), duration=10.0)
    assert scenario.plant.kind == "mujoco" and scenario.plant.wind == "xfrc_applied"
    via_xfrc = simulate(scenario)
    via_qfrc = simulate(scenario.with_values({"plant.wind": "qfrc_applied"}))
    np.testing.assert_allclose(via_qfrc.x, via_xfrc.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(via_qfrc.u, via_xfrc.u, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (('mass="1"', 'mass="0"'), "inertial mass: expected number(s) > 0, got '0'"),
        (('mass="1"', 'mass="nan"'), "inertial mass: expected 1 finite number(s), got 'nan'"),
        (('<geom name="robot_shell"/>', ""), "has no geom 'robot_shell' in body 'robot'"),
        (('diaginertia="0.006458 0.006458 0.01125"', 'diaginertia="1 -2 3"'), "inertial diaginertia: expected number(s) > 0"),
        (('<joint name="robot_y" axis="0 1 0"/>', '<joint name="robot_y" axis="0 1 0" range="1"/>'), "plant.robot:"),
    ],
)
def test_a_bad_user_robot_is_one_line_and_leaves_no_file(tmp_path, monkeypatch, capsys, edit, expected):
    monkeypatch.chdir(tmp_path)
    text = (models_dir() / "point_mass_robot.xml").read_text()
    assert edit[0] in text
    (tmp_path / "robot.xml").write_text(text.replace(*edit))
    scenario = (scenarios_dir() / "paper-case2-dobc.toml").read_text().replace('robot = "point_mass"', 'robot = "robot.xml"')
    (tmp_path / "s.toml").write_text(scenario)
    assert main(["run", "s.toml", "--duration", "1", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "s.toml: plant.robot: " in err and expected in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.xml", "s.toml"]  # no MUJOCO_LOG.TXT, no output


ROBOT_EDITS = {
    "actuator on the wrong joint": (('<velocity name="robot_vx" class="robot" joint="robot_x"/>',
                                     '<velocity name="robot_vx" class="robot" joint="robot_y"/>'),
                                    "actuator 'robot_vx' drives joint 'robot_y', expected 'robot_x'"),
    "a motor, not a servo": (('<velocity name="robot_vx" class="robot" joint="robot_x"/>',
                              '<motor name="robot_vx" class="robot" joint="robot_x"/>'), "is a <motor>, expected a <velocity>"),
    "a slide along z": (('<joint name="robot_x" axis="1 0 0"/>', '<joint name="robot_x" axis="0 0 1"/>'),
                        "joint 'robot_x' slides along 0 0 1, expected 1 0 0"),
    "a hinge for x": (('<joint name="robot_x" axis="1 0 0"/>', '<joint name="robot_x" type="hinge" axis="1 0 0"/>'),
                      "joint 'robot_x' is a hinge joint"),
    "3000-deep nesting": (('<geom name="robot_shell"/>', '<geom name="robot_shell"/>' + "<body>" * 3000 + "</body>" * 3000),
                          "nested more than 64 deep"),
}


@pytest.mark.parametrize("case", sorted(ROBOT_EDITS))
def test_a_robot_that_is_not_what_it_claims_is_refused_before_any_work(tmp_path, case):
    from consensus_mj.resources import models_dir
    from consensus_mj.spec.scenario import ScenarioError

    (old, new), message = ROBOT_EDITS[case]
    text = (models_dir() / "point_mass_robot.xml").read_text()
    assert old in text
    (tmp_path / "robot.xml").write_text(text.replace(old, new))
    source = load_scenario("paper-case2-dobc").source_bytes.decode().replace('robot = "point_mass"', 'robot = "robot.xml"')
    (tmp_path / "s.toml").write_text(source)
    with pytest.raises(ScenarioError, match=f"s.toml: plant.robot: robot model robot.xml: .*{re.escape(message)}"):
        load_scenario(tmp_path / "s.toml")


@pytest.mark.parametrize("kv,mass", [(1e6, 1e-6), (1e5, 1e-6), (1e4, 1e-6)])
def test_a_servo_beyond_what_mujoco_integrates_is_refused(kv, mass):
    """kv = 1e6 on 1e-6 kg was 'proven' and diverged at the first step (mjWARN_BADQACC): refused now."""
    from consensus_mj.spec.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"plant.kv: the servo can accelerate a robot by kv x 25 m/s / mass"):
        load_scenario("paper-case2-dobc").with_values({"plant.kv": kv, "plant.mass": mass})
    assert load_scenario("paper-case2-dobc").with_values({"plant.kv": kv, "plant.mass": 1.0}).plant.kv == kv


# ------------------------------------------------------------- hold paths ---

HOLD_CASES = [
    ("paper-case2-dobc", {}),  # the wind varies over each hold: loop or rollout
    ("paper-case2-dobc", {"plant.wind": "qfrc_applied"}),
    ("paper-case1", {"plant.kind": "mujoco"}),  # no wind: "auto" takes one mj_step(nstep=S) per hold
    ("planar-team", {}),
    ("diffdrive-team", {}),
]


@pytest.mark.parametrize("name, values", HOLD_CASES)
def test_every_hold_path_gives_the_bits_of_the_python_loop(name, values, monkeypatch):
    """One mj_step(nstep=S) call (steady forcing) and mujoco.rollout (one call per hold) step exactly what the loop steps."""
    prepared = prepare(load_scenario(name).with_values({"duration": 0.6, "transient": 0.3, **values}))
    runs = {}
    for path in ("loop", "auto", "rollout"):
        monkeypatch.setattr(MujocoPlant, "hold_path", path)
        runs[path] = execute(prepared)
    assert runs["loop"].status == "ok"
    for path in ("auto", "rollout"):
        for key in ("x", "v", "u", "d", "d_hat"):
            np.testing.assert_array_equal(getattr(runs[path], key), getattr(runs["loop"], key), err_msg=f"{path}: {key}")
        assert runs[path].metrics.tracking == runs["loop"].metrics.tracking
    plant = make_plant(prepared)
    assert plant._steady == (name == "paper-case1")  # the case that takes MuJoCo's own loop under "auto"


@pytest.mark.parametrize("path", ["loop", "auto", "rollout"])
def test_a_solver_warning_is_reported_on_every_hold_path(path, monkeypatch, tmp_path):
    """rollout clears MuJoCo's warning counters when it starts a hold: the plant sums them, so none is lost."""
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warning to MUJOCO_LOG.TXT in the working directory
    monkeypatch.setattr(MujocoPlant, "hold_path", path)
    plant = make_plant(prepare(apply_overrides(load_scenario("paper-case2-dobc"), duration=1.0)))
    plant.reset()
    plant.advance(np.full((1, 4, 2), np.nan))  # a bad command: MuJoCo warns (and zeroes it)
    plant.advance(np.zeros((1, 4, 2)))  # a later hold: rollout starts it with cleared counters
    warning = plant.warning()
    assert warning is not None and "mjWARN_BADCTRL" in warning, warning
    assert plant.warning() is None  # reported once
    plant.reset()
    assert plant.warning() is None
