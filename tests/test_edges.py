"""Edges and messages: winds at the limits of floats are one line, directions are scaled before they are
normalized, missing facts carry no unit, a second init keeps the user's robot, a run's error line is said once."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_mj import load_scenario
from consensus_mj.cli import main
from consensus_mj.io.report import _opt
from consensus_mj.model.certificate import Omitted
from consensus_mj.resources import scenarios_dir

BASE = ((scenarios_dir() / "paper-case2-dobc.toml").read_text().replace('kind = "mujoco"', 'kind = "ideal"')
        .replace("duration = 60.0", "duration = 2.0").replace("transient = 30.0", "transient = 1.0"))


@pytest.mark.parametrize("extra, words", [
    ('kind = "turbulence"\nintensity = 0.3\nlength_scale = 5e-324', "length_scale: expected a number >= 0.001"),
    ('kind = "turbulence"\nintensity = 0.3\nlength_scale = 1e-307', "length_scale: expected a number >= 0.001"),
    ('kind = "gust"\namplitude = 1.0\nduration = 1e-308\ntimes = [0.5]', "duration: expected a number >= 1e-6, got 1e-308"),
])
def test_winds_at_the_edge_of_floats_are_one_line_and_exit_2(tmp_path, capsys, extra, words):
    path = tmp_path / "s.toml"
    path.write_text(BASE + f"\n[[disturbance.extra]]\n{extra}\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "disturbance.extra[0]." in err and words in err, err
    assert not (tmp_path / "out").exists()


def test_a_tiny_direction_is_a_direction_and_a_missing_fact_has_no_unit(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE + '\n[[disturbance.extra]]\nkind = "gust"\namplitude = 1.0\nduration = 0.5\ntimes = [0.5]\n'
                           'direction = [1e-200, 1e-200]\n')
    s = load_scenario(path)
    np.testing.assert_allclose(s.disturbance.extra[0].direction, [2 ** -0.5, 2 ** -0.5], rtol=1e-15)
    assert _opt(None, Omitted.SIZE_LIMIT, unit=" /s") == f"n/a ({Omitted.SIZE_LIMIT.value})"
    assert _opt(-0.25, unit=" /s") == "-0.25 /s"


def test_a_second_init_keeps_the_robot_file_that_is_there_and_force_never_replaces_an_edited_one(tmp_path, capsys):
    into = tmp_path / "mine"
    assert main(["init", "paper-case2-dobc", str(into)]) == 0
    assert main(["init", "paper-case2-open", str(into)]) == 0  # the same robot file, byte for byte: no obstacle
    (into / "point_mass_robot.xml").write_text("<!-- mine -->\n")
    assert main(["init", "paper-case2-dobc", str(into), "--force"]) == 0
    assert (into / "point_mass_robot.xml").read_text() == "<!-- mine -->\n"
    assert "kept your edited" in capsys.readouterr().out


def test_show_of_a_directory_names_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["show", "."]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("consensus-mj: error: .: "), err
