"""Scenario validation (consensus_mj.spec): one class of hostile input per test."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.pipeline import apply_overrides
from consensus_mj.spec.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    scenario_json_schema,
)
from consensus_mj.spec.schema import Plant
from consensus_mj.spec.setup import realize

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()


def parse(old: str, new: str, **kwargs) -> Scenario:
    assert old in BASE, old
    return parse_scenario(BASE.replace(old, new, 1), source="t.toml", **kwargs)


def refused(old: str, new: str, match: str) -> str:
    with pytest.raises(ScenarioError, match=match) as info:
        parse(old, new)
    message = str(info.value)
    assert "\n" not in message and message.startswith("t.toml: ") and "\x1b" not in message
    return message


def test_the_bundled_scenario_is_accepted_and_keeps_its_bytes(tmp_path):
    path = tmp_path / "copy.toml"
    path.write_bytes(BASE.encode())
    s = load_scenario(path)
    assert s.source_bytes == BASE.encode() and s.controller.intersample == "model"  # the default (docs/theory.md, section 5)
    d = s.disturbance
    assert not d.W.flags.writeable and not d.xi0.flags.writeable and not s.observer.K.flags.writeable
    assert parse("[controller]", '[controller]\nintersample = "model"').controller.intersample == "model"
    refused("[controller]", '[controller]\nintersample = "zoh"', r"controller.intersample: expected one of 'hold' or 'model'")


# ------------------------------------------------------------ numbers ---


@pytest.mark.parametrize("old, new, match", [
    ("duration = 60.0", "duration = 1e308", r"^t.toml: duration: expected a number <= 1e6, got 1e\+308$"),
    ("duration = 60.0", "duration = nan", r"duration: expected a finite number, got nan"),
    ("duration = 60.0", "duration = true", r"duration: expected a number, got a boolean"),
    ("duration = 60.0", 'duration = "60"', r"duration: expected a number, got a string"),
    ("control_period = 0.01", "control_period = 1e-9", r"controller.control_period: expected a number >= 1e-5"),
    ("control_period = 0.01", "control_period = 2.0", r"controller.control_period: expected a number <= 1"),
    ("gamma = 2.0", "gamma = 1e7", r"controller.gamma: expected a number <= 1e6"),
    ("kv = 200.0", "kv = -inf", r"plant.kv: expected a finite number"),
    ("mass = 1.0", "mass = 0", r"plant.mass: expected a number > 0"),
    ("timestep = 0.002", "timestep = 1e-9", r"plant.timestep: expected a timestep in \[1e-6, 0.1\] s"),
    ("timestep = 0.002", "timestep = 0.5", r"plant.timestep: expected a number <= 0.1"),
    ("offset = { uniform = [0.0, 5.0] }", "offset = 1e7", r"reference.x.offset: expected a number <= 1e6"),
    ("offset = { uniform = [0.0, 5.0] }", "offset = { uniform = [0.0, 5e9] }", r"reference.x.offset.uniform\[1\]: expected a number <= 1e6"),
    ("positions = { uniform = [0.0, 5.0] }", "positions = [[0, 1], [2, 3], [4, 5], [6, 1e9]]", r"initial.positions\[3\]\[1\]: expected a number in \[-1e6, 1e6\]"),
    ("{ amplitude = 1.0, frequency = 1.0 },", "{ amplitude = -1e7, frequency = 1.0 },", r"reference.x.sines\[0\].amplitude: expected a number >= -1e6"),
    ("{ amplitude = 1.0, frequency = 1.0 },", "{ amplitude = 1.0, frequency = 1e5 },", r"reference.x.sines\[0\].frequency: expected a number <= 10000"),
    ("{ amplitude = 1.0, frequency = 1.0 },", "{ amplitude = 1.0, frequency = -1.0 },", r"reference.x.sines\[0\].frequency: expected a number >= 0"),
    ("settling_tolerance = 0.05", "settling_tolerance = 1e10", r"metrics.settling_tolerance: expected a number <= 1e9"),
    ("settling_tolerance = 0.05", "divergence_limit = 0.0", r"metrics.divergence_limit: expected a number > 0"),
    ("max_settling_time = 33.9", "max_settling_time = inf", r"regression.max_settling_time: expected a finite number"),
    ("max_settling_time = 33.9", "max_settling_time = -1.0", r"regression.max_settling_time: expected a number > 0"),
    ("W = [[0.0, 2.0], [-2.0, 0.0]]", "W = [[0.0, 2e7], [-2.0, 0.0]]", r"disturbance.W\[0\]\[1\]: expected a number in"),
    ("[1, 2], [1, 4]", "[1, 2, nan], [1, 4]", r"topology.graphs\[0\].edges\[0\]\[2\]: expected a finite number, got nan"),
    ("[1, 2], [1, 4]", "[1, 2, 1e300], [1, 4]", r"topology.graphs\[0\].edges\[0\]\[2\]: expected a weight in \(0, 1e6\]"),
    ("[1, 2], [1, 4]", "[1.0, 2], [1, 4]", r"topology.graphs\[0\].edges\[0\]\[0\]: expected an agent number"),
    ("pinned = [3]", "pinned = [[3, -1.0]]", r"topology.graphs\[0\].pinned\[0\]\[1\]: expected a weight"),
    ("seed = 1", "seed = 1.5", r"seed: expected an integer, got a number \(1.5\)"),
    ("seed = 1", "seed = -1", r"seed: expected an integer >= 0"),
    ("agents = 4", "agents = 2001", r"agents: expected an integer <= 2000"),
])
def test_numbers_are_finite_and_in_range(old, new, match):
    refused(old, new, match)


# -------------------------------------------------------------- timing ---


def test_switching_and_timing_rules():
    refused("period = 5.0", "period = 1e-300", r"topology.period: expected a period >= controller.control_period = 0.01 s")
    refused("period = 5.0", "switch_times = [1e300]\nsequence = [\"a\", \"b\"]", r"topology.switch_times\[0\]: expected a number <= 1e6")
    # A switch after the end is never reached (a run shortened with --duration stays valid).
    late = parse_scenario(BASE.replace("period = 5.0", "switch_times = [70.0]\nsequence = [\"a\", \"b\"]"), source="t.toml")
    assert late.topology.switch_times == (70.0,) and set(realize(late).modes().tolist()) == {0}
    refused("period = 5.0", "switch_times = [2.0, 1.0]\nsequence = [\"a\", \"b\", \"c\"]", r"topology.switch_times\[1\]: expected strictly increasing")
    refused("period = 5.0", "switch_times = [1.0]\nsequence = [\"a\", \"q\"]", r"topology.sequence\[1\]: no graph named 'q'")
    refused("period = 5.0", "", r"topology: 4 graphs need a switching rule")
    text = BASE.replace("duration = 60.0", "duration = 1e5").replace("period = 5.0", "period = 0.05")
    with pytest.raises(ScenarioError, match=r"topology.period: expected at most 1000000 switches in the run"):
        parse_scenario(text, source="t.toml")
    refused("duration = 60.0", "duration = 60.005", r"duration: expected a whole number of control periods")
    text = BASE.replace("duration = 60.0", "duration = 1000.0").replace("control_period = 0.01", "control_period = 1e-5")
    with pytest.raises(ScenarioError, match=r"controller.control_period: 1e\+08 control steps .* is more than 5e7"):
        parse_scenario(text, source="t.toml")
    refused("transient = 30.0", "transient = 60.0", r"transient: expected a time in \[0, duration = 60\) s")
    refused("[metrics]", "[recording]\nrate = 30.0\n[metrics]", r"recording.rate: expected the control rate 100 Hz divided by a whole number of at most the run's 6000 control steps, got 30 Hz")


def test_memory_estimate_is_refused_before_allocating():
    text = BASE.replace("agents = 4", "agents = 2000").replace("duration = 60.0", "duration = 1e5")
    text = text.replace("period = 5.0", "period = 50.0").replace("control_period = 0.01", "control_period = 0.002")
    with pytest.raises(ScenarioError, match=r"duration: the recorded arrays would take .* GiB \(limit 8 GiB\)"):
        parse_scenario(text, source="t.toml")


def test_with_values_runs_the_same_validation():
    s = load_scenario("paper-case2-dobc")
    for value, match in [(1e308, r"duration: expected a number <= 1e6"), (float("nan"), r"duration: expected a finite number"),
                         ("10", r"duration: expected a number, got a string"), (-1.0, r"duration: expected a number > 0")]:
        with pytest.raises(ScenarioError, match=r"^paper-case2-dobc.toml: " + match):
            s.with_values({"duration": value})
    # A changed duration keeps the file's transient at its fraction (the overrides' rule); set together, both are taken.
    assert apply_overrides(s, duration=10.0).transient == pytest.approx(5.0)
    assert s.with_values({"duration": 10.0, "transient": 1.0}).transient == 1.0
    with pytest.raises(ScenarioError, match=r"^paper-case2-dobc.toml: transient: expected a time in \[0, duration = 10\) s, got 30.0$"):
        s.with_values({"duration": 10.0})  # a literal key change: the file's transient 30 s no longer fits
    with pytest.raises(ScenarioError, match=r"seed: expected an integer >= 0"):
        s.with_values({"seed": -3})
    with pytest.raises(ScenarioError, match=r"controller.control_period: expected an integer multiple of plant.timestep = 0.003 s"):
        s.with_values({"plant.kind": "mujoco", "plant.timestep": 0.003})
    with pytest.raises(ScenarioError, match=r"topology.period: expected a period >= controller.control_period"):
        s.with_values({"topology.period": 1e-9})
    with pytest.raises(ScenarioError, match=r"controller.gamma: expected a finite number"):
        s.with_values({"controller.gamma": float("inf")})
    # A label names what the user typed instead of the file.
    with pytest.raises(ScenarioError, match=r"^--set controller.gamma=inf: expected a finite number, got inf$"):
        s.with_values({"controller.gamma": float("inf")}, labels={"controller.gamma": "--set controller.gamma=inf"})
    assert s.with_values({"observer.enabled": False}).observer.enabled is False
    same = s.with_values({"seed": s.seed})
    assert same.topology == s.topology and same.reference == s.reference and same.plant == s.plant
    np.testing.assert_array_equal(same.disturbance.xi0, s.disturbance.xi0)
    np.testing.assert_array_equal(same.observer.K, s.observer.K)
    assert same.source_bytes == s.source_bytes and same.source == s.source


# -------------------------------------------------------- shapes, sizes ---


@pytest.mark.parametrize("old, new, match", [
    ("W = [[0.0, 2.0], [-2.0, 0.0]]", "W = [" + ", ".join(["[" + ", ".join(["0.0"] * 17) + "]"] * 17) + "]", r"disturbance.W: expected an exosystem order m <= 16"),
    ("{ amplitude = 1.0, frequency = 1.0 },", "{ amplitude = 1.0, frequency = 1.0 }, " * 65, r"reference.x.sines: expected at most 64 entries"),
])
def test_sizes_are_bounded(old, new, match):
    refused(old, new, match)


def test_generated_topology_is_bounded():
    text = BASE.replace("period = 5.0", "generate = { modes = 65 }")
    text = re.sub(r"\[\[topology.graphs\]\]\n(name = .*\n)(edges = .*\n)(pinned = .*\n)", "", text)
    with pytest.raises(ScenarioError, match=r"topology.generate.modes: expected an integer <= 64"):
        parse_scenario(text, source="t.toml")
    with pytest.raises(ScenarioError, match=r"topology.generate.extra_edges: expected at most agents \(agents - 1\) = 12"):
        parse_scenario(text.replace("modes = 65", "modes = 1, extra_edges = 13"), source="t.toml")
    with pytest.raises(ScenarioError, match=r"topology.generate.pinned: expected at most 4 pinned agents"):
        parse_scenario(text.replace("modes = 65", "modes = 1, pinned = 5"), source="t.toml")


def test_graph_rules():
    refused("[4, 3]]\npinned = [3]", "[4, 4]]\npinned = [3]", r"topology.graphs\[0\].edges\[4\]: self-loop on agent 4")
    refused("[4, 3]]\npinned = [3]", "[4, 3], [4, 3]]\npinned = [3]", r"topology.graphs\[0\].edges\[5\]: duplicate edge \[4, 3\]")
    refused("[4, 3]]\npinned = [3]", "[4, 3]]\npinned = [3, 3]", r"topology.graphs\[0\].pinned\[1\]: agent 3 is pinned twice")
    refused("[4, 3]]\npinned = [3]", "[4, 3]]\npinned = [9]", r"topology.graphs\[0\].pinned\[0\]: agent 9 does not exist \(agents are 1..4\)")
    refused('name = "b"', 'name = "a"', r"topology.graphs\[1\].name: duplicate graph name 'a'")
    refused('name = "b"', 'name = "../b"', r"topology.graphs\[1\].name: expected a name matching")


# ---------------------------------------------------------- observer ---


def test_observer_rules():
    refused("K = [-3.0, 1.0]", "K = [-3.0, 1.0]\npoles = [-1.0, -2.0]", r"observer.poles: give either K or poles")
    refused("K = [-3.0, 1.0]", "poles = [-1.0, -1.0]", r"observer.poles: expected distinct poles")
    refused("K = [-3.0, 1.0]", "poles = [[-1.0, 1.0], [-1.0, 2.0]]", r"observer.poles: expected poles closed under complex conjugation")
    refused("C = [1.0, 0.0]", "C = [0.0, 0.0]", r"disturbance.C: \(disturbance.W, disturbance.C\) is not observable")
    np.testing.assert_allclose(parse("K = [-3.0, 1.0]", "poles = [-1.0, -2.0]").observer.K, [-3.0, 1.0], atol=1e-9)


# ----------------------------------------------------- names and text ---


@pytest.mark.parametrize("name", ["../../evil", "/abs/path", "..", "a" * 5000, "a\u0000b", "\u001b[31mred", "", "x y"])
def test_unsafe_names_are_refused(name):
    escaped = json.dumps(name)
    message = refused('name = "paper-case2-dobc"', f"name = {escaped}", r"^t.toml: name: expected ")
    assert len(message) < 300


def test_description_is_plain_bounded_text():
    refused('description = "', 'description = "\\u001b[2J', r"description: expected text without control characters .* got \\x1b")
    refused('description = "', 'description = "\\u0007', r"description: expected text without control characters")
    refused('description = "', 'description = "' + "x" * 10_001, r"description: expected at most 10000 characters")
    assert "\n" in parse('description = "', 'description = "two\\nlines\\t').description


def test_default_name_is_made_safe():
    text = BASE.replace('name = "paper-case2-dobc"\n', "")
    assert parse_scenario(text, source="t.toml", default_name="my run (1)").name == "my_run__1_"
    assert parse_scenario(text, source="t.toml", default_name="..").name.startswith("scenario")


# -------------------------------------------------------- nesting, TOML ---


def test_deep_nesting_is_one_line():
    for text in ["x = " + "[" * 5000, "x = " + "[" * 5000 + "]" * 5000, "x = " + "{a = " * 3000 + "1" + "}" * 3000]:
        with pytest.raises(ScenarioError, match=r"^t.toml: invalid TOML") as info:
            parse_scenario(text, source="t.toml")
        assert "\n" not in str(info.value)
    refused("duration = 60.0", "duration = [[[[[1.0]]]]]", r"duration\[0\]\[0\]\[0\]\[0\]: expected tables and arrays nested at most 6 deep")
    refused("W = [[0.0, 2.0], [-2.0, 0.0]]", "W = [[[0.0]]]", r"disturbance.W\[0\]\[0\]: expected a 2-D numeric array, got arrays nested deeper")


# --------------------------------------------------------------- files ---


def test_file_types_are_checked_before_reading(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match=r"^fifo.toml: cannot read file \(a FIFO, expected a regular file\)$"):
        load_scenario(fifo)
    zero = tmp_path / "zero.toml"
    zero.symlink_to("/dev/zero")
    with pytest.raises(ScenarioError, match=r"^zero.toml: cannot read file \(a character device"):
        load_scenario(zero)
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    with pytest.raises(ScenarioError, match=r"^dir.toml: cannot read file \(a directory"):
        load_scenario(folder)
    big = tmp_path / "big.toml"
    with open(big, "wb") as handle:
        handle.truncate(16 * 2**20 + 1)
    with pytest.raises(ScenarioError, match=r"^big.toml: cannot read file \(16777217 bytes, more than 16 MiB\)$"):
        load_scenario(big)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(BASE.encode() + b"\xff")
    with pytest.raises(ScenarioError, match=r"^bin.toml: cannot read file \(not UTF-8"):
        load_scenario(binary)


def test_robot_model_must_be_a_small_regular_xml_file(tmp_path):
    def load(robot: str) -> Scenario:
        path = tmp_path / "r.toml"
        path.write_text(BASE.replace('robot = "point_mass"', f'robot = "{robot}"'))
        return load_scenario(path)

    with pytest.raises(ScenarioError, match=r"r.toml: plant.robot: model file 'nope.xml' does not exist \(looked in"):
        load("nope.xml")
    with pytest.raises(ScenarioError, match=r"plant.robot: expected point_mass, planar, diff_drive or a path to an MJCF robot file \(.xml\)"):
        load("robot.txt")
    (tmp_path / "dir.xml").mkdir()
    with pytest.raises(ScenarioError, match=r"plant.robot: model file 'dir.xml' is not a regular file"):
        load("dir.xml")
    (tmp_path / "zero.xml").symlink_to("/dev/zero")
    with pytest.raises(ScenarioError, match=r"plant.robot: model file 'zero.xml' is not a regular file"):
        load("zero.xml")
    with open(tmp_path / "big.xml", "wb") as handle:
        handle.truncate(16 * 2**20 + 1)
    with pytest.raises(ScenarioError, match=r"plant.robot: model file 'big.xml' is .* more than 16 MiB"):
        load("big.xml")
    (tmp_path / "empty.xml").write_text("<mujoco/>")  # what the plant needs is checked when the file is loaded
    with pytest.raises(ScenarioError, match=r"plant.robot: robot model empty.xml has no default class 'robot'"):
        load("empty.xml")
    from consensus_mj.resources import models_dir

    (tmp_path / "ok.xml").write_bytes((models_dir() / "point_mass_robot.xml").read_bytes())
    assert load("ok.xml").plant.robot == str((tmp_path / "ok.xml").resolve())


# -------------------------------------------------------------- schema ---


def test_json_schema_is_valid_and_strict():
    schema = json.loads(json.dumps(scenario_json_schema()))
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert schema["additionalProperties"] is False and schema["type"] == "object"
    controller = schema["$defs"]["Controller"]
    assert controller["additionalProperties"] is False
    assert "gamma" in controller["required"] and "controller" in schema["required"]
    assert schema["properties"]["controller"] == {"$ref": "#/$defs/Controller"}
    assert "[s]" in schema["properties"]["duration"]["description"]
    assert schema["properties"]["duration"]["maximum"] == 1e6
    assert controller["properties"]["control_period"]["minimum"] == 1e-5
    for name, table in schema["$defs"].items():
        if table.get("type") == "object":
            assert table.get("additionalProperties") is False, name


# ------------------------------------------------------------ sweeps ---


def test_the_sweep_table_and_sweep_bounds_are_validated():
    extra = '\nmax_p95_rms_after_transient = 0.03\nmax_failed_runs = 0\n\n[sweep]\nseeds = "1-8"\nset = { "controller.gamma" = [1.0, 2.0] }\n'
    s = parse_scenario(BASE + extra, source="t.toml")
    assert s.sweep.seeds == "1-8" and s.sweep.set == {"controller.gamma": (1.0, 2.0)}
    assert s.regression.max_p95_rms_after_transient == 0.03 and s.regression.max_failed_runs == 0
    assert s.regression.bounds()["max_p95_rms_after_transient"] == 0.03
    assert s.with_values({"seed": 2}).sweep == s.sweep
    refused("[plant]", '[sweep]\nseeds = "x"\n\n[plant]', r"sweep.seeds: expected a name matching")
    refused("[plant]", '[sweep]\nseeds = "1-2"\nsteps = 3\n\n[plant]', r"sweep.steps: unknown key")
    refused("[plant]", '[sweep]\nset = {}\n\n[plant]', r"sweep.seeds: missing")
    refused("max_settling_time = 33.9", "max_failed_runs = -1", r"regression.max_failed_runs: expected an integer >= 0")


# ------------------------------------------------- differential drive ---


def test_a_diff_drive_scenario_loads_with_its_plant_keys():
    s = parse('robot = "point_mass"', 'robot = "diff_drive"\nhandle_offset = 0.1\nwheel_kv = 0.02\nfriction = 0.8')
    assert (s.plant.robot, s.plant.handle_offset, s.plant.wheel_kv, s.plant.friction) == ("diff_drive", 0.1, 0.02, 0.8)
    defaults = parse('robot = "point_mass"', 'robot = "diff_drive"').plant
    assert (defaults.handle_offset, defaults.wheel_kv, defaults.friction) == (0.08, 0.0033, 1.0)
    default = {key: Plant.model_fields[key].default for key in ("handle_offset", "wheel_kv", "friction")}
    assert default == {"handle_offset": 0.08, "wheel_kv": 0.0033, "friction": 1.0}
    same = apply_overrides(s, duration=10.0)  # through the file format and back
    assert same.plant == s.plant
    bundled = load_scenario("diffdrive-team")
    assert bundled.plant.robot == "diff_drive" and bundled.plant.kind == "mujoco"
    assert "handle_offset" in json.dumps(scenario_json_schema())


@pytest.mark.parametrize("new, match", [
    ("handle_offset = 0.0", r"^t.toml: plant.handle_offset: expected a number > 0, got 0.0$"),
    ("handle_offset = 1.5", r"^t.toml: plant.handle_offset: expected a number <= 1, got 1.5$"),
    ("wheel_kv = -0.01", r"^t.toml: plant.wheel_kv: expected a number > 0, got -0.01$"),
    ("wheel_kv = nan", r"^t.toml: plant.wheel_kv: expected a finite number, got nan$"),
    ("friction = 6.0", r"^t.toml: plant.friction: expected a number <= 5, got 6.0$"),
    ('friction = "high"', r"^t.toml: plant.friction: expected a number, got a string \('high'\)$"),
])
def test_diff_drive_keys_out_of_range_are_refused_in_one_line(new, match):
    refused('robot = "point_mass"', 'robot = "diff_drive"\n' + new, match)
