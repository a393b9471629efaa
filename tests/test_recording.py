"""Rerun recordings: content read back, blueprint, each run's own verdict, validity after faults."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from conftest import require_gl
from rundirs import write_run_dir

from consensus_mj.core.enums import EventKind, LawKind, Omitted, RunStatus
from consensus_mj.io.recording import RecordedRun, recorded_runs, run_name, write_recording
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.pipeline import compare, execute, make_plant, prepare, prepare_setup
from consensus_mj.spec.scenario import load_scenario

RERUN = Path(sys.executable).with_name("rerun")


def entity_rows(path: Path, entity: str, column: str) -> tuple[np.ndarray, list]:
    """(sim_time in s, values) of one entity's temporal column, sorted by time."""
    times, values = [], []
    for chunk in RrdReader(path).store().stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        times.extend(batch.column("sim_time").cast("int64").to_pylist())
        values.extend(batch.column(column).to_pylist())
    order = np.argsort(times, kind="stable")
    return np.asarray(times, dtype=float)[order] * 1e-9, [values[i] for i in order]


def entities(path: Path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(path).store().stream()}


def texts(path: Path) -> dict[str, str]:
    """The static text documents of a recording by entity (summary, conditions)."""
    found = {}
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        if chunk.is_static and "TextDocument:text" in batch.schema.names:
            text = batch.column("TextDocument:text").to_pylist()[0]
            found[chunk.entity_path] = text[0] if isinstance(text, list) else text
    return found


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "RERUN_ANALYTICS": "0"})


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """paper-case2-dobc on its MuJoCo plant for 20 s: run directory and recording written by the functions."""
    out = tmp_path_factory.mktemp("rec") / "run"
    prepared = prepare("paper-case2-dobc", duration=20)
    result = execute(prepared)
    assert result.status == RunStatus.OK
    write_run_dir(out, {"": result})
    assert write_recording(out / "recording.rrd", prepared, [("", "DOBC", result, prepared.certificate)]) == []
    return out


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """A 10 s comparison on the ideal plant, each run with the certificate of its own law."""
    out = tmp_path_factory.mktemp("cmp") / "cmp"
    prepared = prepare("paper-case2-dobc", plant="ideal", duration=10)
    open_loop = prepare_setup(prepared.setup, law=LawKind.LAW7, allow_unproven=True)
    results, combined = compare(prepared, open_loop=open_loop)
    write_run_dir(out, results, combined=combined)
    runs = recorded_runs(results, {"dobc": prepared.certificate, "open": open_loop.certificate})
    assert write_recording(out / "recording.rrd", prepared, runs) == []
    return out, prepared, open_loop, combined


def test_tracking_error_column_equals_the_arrays(recorded_run):
    path = recorded_run / "recording.rrd"
    with np.load(recorded_run / "trajectory.npz") as data:
        error = data["x"] - data["x_ref"][:, None, :]
        t = data["t"]
    for axis, a in (("x", 0), ("y", 1)):
        times, values = entity_rows(path, f"/plots/error/{axis}", "Scalars:scalars")
        values = np.array(values)  # (T, agents + team rms + team max)
        np.testing.assert_allclose(times, t, atol=1e-9)
        for agent in (1, 4):
            np.testing.assert_allclose(values[:, agent - 1], error[:, agent - 1, a], rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(values[:, 4], np.sqrt(np.mean(error[:, :, a] ** 2, axis=1)), rtol=1e-6, atol=1e-12)


def test_topology_switches_appear_at_their_sim_time(recorded_run):
    path = recorded_run / "recording.rrd"
    times, labels = entity_rows(path, "/comm/mode", "Points2D:labels")
    # Period 5 s over a 20 s run: the switch at 20 s acts on the last sample.
    np.testing.assert_allclose(times, [0.0, 5.0, 10.0, 15.0, 20.0], atol=1e-9)
    metrics = json.loads((recorded_run / "metrics.json").read_text())
    switch_times = [e["t"] for e in metrics["events"] if e["kind"] == EventKind.SWITCH]
    np.testing.assert_allclose(times[1:], switch_times, atol=1e-9)
    # Mode a at t = 0: only agent 3 is pinned, so the leader feeds 3 alone; mode b pins 2.
    assert labels[0] == ["mode 'a' from t = 0.00 s: x0 feeds agent(s) 3"]
    assert labels[1] == ["mode 'b' from t = 5.00 s: x0 feeds agent(s) 2"]
    # One arrowhead per edge: the five agent edges of mode a and its one pinning edge.
    _, arrows = entity_rows(path, "/comm/arrows", "Arrows2D:vectors")
    assert len(arrows[0]) == 6
    _, pins = entity_rows(path, "/comm/pins", "LineStrips2D:strips")
    assert pins[0]  # dashes of the x0 -> 3 edge
    _, summary = entity_rows(path, "/comm/summary", "TextDocument:text")
    assert "mode 'a' from t = 0.00 s" in summary[0][0] and "| **a** (now) | 5 | 1 |" in summary[0][0]


def test_blueprint_and_content_are_there(recorded_run):
    path = recorded_run / "recording.rrd"
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert len(list(reader.store(store=reader.blueprints()[0]).stream())) > 0
    found = entities(path)
    for entity in ("/world/agents", "/world/leader", "/world/leader_path", "/world/trails", "/world/wind", "/world/floor",
                   "/plots/position/x", "/plots/disturbance/y", "/plots/error/y",
                   "/plots/leader_velocity/x", "/comm/nodes", "/comm/edges", "/comm/pins", "/comm/summary", "/events",
                   "/summary", "/conditions", "/world/eye_wide", "/world/eye_narrow", "/plots/control_effort/speed",
                   "/plots/control_effort/at_limit", "/plots/error_log10"):
        assert entity in found, entity
    _, summary = entity_rows(path, "/summary", "TextDocument:text")
    assert summary == []  # static only
    assert verify(path).returncode == 0


def test_summary_holds_results_and_verdict_and_conditions_hold_the_bounds(recorded_run):
    found = texts(recorded_run / "recording.rrd")
    summary, conditions = found["/summary"], found["/conditions"]
    assert ("Verdict:** proven for DOBC (26) + observer (21): the sampled loop's product over its schedule is stable "
            "(growth -0.") in summary
    assert "rms x - x0 after" in summary and "plant **mujoco**" in summary and "DOBC (26) + observer (21)" in summary
    assert "14.57" in conditions and "2.218" in conditions and "sampled-data" in conditions
    assert "mujoco point-mass servo kv=200" in conditions and "physics step 0.002 s" in conditions
    # Quantities the gate did not compute say why, by their own reason.
    # Figures the gate did not compute: one line says where they come from, each one says n/a (analyze).
    assert f"n/a ({Omitted.NOT_NEEDED.value})" not in conditions and "n/a (analyze)" in conditions
    assert conditions.count("`consensus-mj analyze paper-case2-dobc` computes every one") == 1
    assert "size limits" not in conditions
    assert "docs/theory.md, section 3, erratum 3" in conditions and "NOTES.md" not in conditions + summary
    assert len(summary.splitlines()) <= 22  # fits the default pane (checked by eye in the viewer)


def test_compare_holds_both_runs(compared):
    out, _, _, combined = compared
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["runs"]) == {"dobc", "open"}
    assert metrics["runs"]["dobc"]["dobc"] is True and metrics["runs"]["open"]["dobc"] is False
    assert combined.dobc_improvement > 1.0
    found = entities(out / "recording.rrd")
    assert {"/dobc/world/agents", "/open/world/agents", "/dobc/plots/error/x", "/open/plots/error/x",
            "/compare/error/x", "/compare/error_log10"} <= found
    with np.load(out / "trajectory_dobc.npz") as a, np.load(out / "trajectory_open.npz") as b:
        np.testing.assert_array_equal(a["x"][0], b["x"][0])  # identical initial conditions
        np.testing.assert_array_equal(a["d"][0], b["d"][0])  # and disturbances
    assert verify(out / "recording.rrd").returncode == 0


def test_each_run_of_a_compare_shows_its_own_verdict(compared):
    from consensus_mj.sim.proof import verdict_text

    out, prepared, open_loop, _ = compared
    found = texts(out / "recording.rrd")
    verdicts = {"dobc": verdict_text(prepared.certificate), "open": verdict_text(open_loop.certificate)}
    assert verdicts["dobc"] != verdicts["open"]  # two loops, two certificates
    for label, other in (("dobc", "open"), ("open", "dobc")):
        assert f"**Verdict:** {verdicts[label]}" in found[f"/{label}/conditions"]
        assert verdicts[other] not in found[f"/{label}/conditions"]
    assert "**Verdict:** proven for law (7), no observer: " in found["/open/summary"]
    assert "**Verdict:** proven for DOBC (26) + observer (21): " in found["/dobc/summary"]
    assert "no disturbance estimate: law (7), no observer, d_hat = 0" in found["/open/conditions"] and "eig(W + K C)" not in found["/open/conditions"]
    assert "eig(W + K C) = -2, -1: Hurwitz" in found["/dobc/conditions"]
    assert found["/open/summary"].startswith("### paper-case2-dobc: law (7), no observer")
    # Each run's transient facts are its own loop's.
    for label, p in (("dobc", prepared), ("open", open_loop)):
        gain = p.certificate.sampled.velocity_peak_gain
        assert f"per m/s of initial leader-velocity error {gain:.4g} s" in found[f"/{label}/conditions"]


def test_a_run_logged_with_another_laws_certificate_is_refused(compared, tmp_path):
    _, prepared, open_loop, _ = compared
    result = execute(prepared)
    with pytest.raises(ValueError, match="executed dobc but is logged with the certificate of law7"):
        write_recording(tmp_path / "r.rrd", prepared, [RecordedRun("", "DOBC", result, open_loop.certificate)])
    assert not (tmp_path / "r.rrd").exists()


def test_an_unproven_run_says_what_fails(tmp_path):
    scenario = load_scenario("paper-case2-dobc").with_values({"controller.gamma": 20.0})
    prepared = prepare(scenario, plant="ideal", duration=2, allow_unproven=True)
    assert not prepared.certificate.proven
    result = execute(prepared)
    write_recording(tmp_path / "r.rrd", prepared, [("", "", result, prepared.certificate)])
    found = texts(tmp_path / "r.rrd")
    growth = prepared.certificate.sampled.schedule_growth_rate_per_s
    assert (f"**Verdict:** UNPROVEN for DOBC (26) + observer (21) (refused without --allow-unproven): the sampled loop "
            f"grows over its schedule ({growth:.4g}/s) [controller.gamma]") in found["/summary"]
    assert found["/summary"].startswith("### paper-case2-dobc: DOBC")  # an empty name gets the default one
    assert "UNPROVEN" in found["/conditions"]
    _, events = entity_rows(tmp_path / "r.rrd", "/events", "TextLog:text")
    assert any("refused without --allow-unproven" in str(e) for e in events)


def test_quantities_not_computed_give_their_own_reason():
    from consensus_mj.io.markdown import conditions_markdown, summary_markdown
    from consensus_mj.model.certificate import Problem, ProblemKind, Verdict

    prepared = prepare("swarm-100", plant="ideal", duration=1)  # 100 agents: the worst-case transient gain is too large
    result = execute(prepared)
    c = prepared.certificate
    text = conditions_markdown(prepared.scenario, result, c, "t")
    assert f"worst-case peak gain from the initial position errors n/a ({Omitted.SIZE_LIMIT.value})" in text
    # The bounds the gate did not need: each says n/a (analyze), one line says that consensus-mj analyze computes them.
    assert "n/a (analyze)" in text and "`consensus-mj analyze swarm-100` computes every one" in text
    assert "size limits" not in text
    # A schedule product too large to form, and no dwell-time certificate: not certified, each for its reason.
    unformed = dataclasses.replace(
        c, sampled=dataclasses.replace(c.sampled, schedule_growth_rate_per_s=None, growth_omitted=Omitted.SIZE_LIMIT),
        switching=dataclasses.replace(c.switching, dwell_time_s=None, dwell_omitted=Omitted.SIZE_LIMIT),
        verdict=Verdict(proven=False, basis=None, problems=(Problem(ProblemKind.NOT_CERTIFIED, "controller.gamma"),)))
    text = conditions_markdown(prepared.scenario, result, unformed, "t")
    assert f"growth rate of the error **n/a ({Omitted.SIZE_LIMIT.value})**" in text
    assert f"dwell-time certificate n/a ({Omitted.SIZE_LIMIT.value})" in text
    summary = summary_markdown(prepared.scenario, result, unformed, "t")
    assert (f"the switched loop is not certified (schedule product: n/a ({Omitted.SIZE_LIMIT.value}); dwell-time "
            f"certificate n/a ({Omitted.SIZE_LIMIT.value}) against a shortest dwell of ") in summary


def test_a_schedule_stable_although_its_modes_are_not_says_so():
    """gamma = 14 on the paper graphs: every mode's sampled map grows, the a-b-c-d cycle decays."""
    from consensus_mj.io.markdown import verdict_summary

    scenario = load_scenario("paper-case2-dobc").with_values({"controller.gamma": 14.0})
    c = prepare(scenario, plant="ideal", duration=2).certificate
    assert c.proven and len(c.unstable_alone()) == 4
    assert verdict_summary(c).endswith(", although mode(s) 'a', 'b', 'c', 'd' alone are not Schur stable")


def test_display_names():
    assert run_name("", LawKind.DOBC) == "DOBC" and run_name("", LawKind.LAW7) == "law (7), no observer"
    assert run_name("dobc", LawKind.DOBC) == "DOBC (26) + observer (21)" and run_name("open", LawKind.LAW7) == "law (7), no observer"


def test_a_run_stopped_by_an_error_keeps_a_valid_recording(tmp_path, monkeypatch):
    from consensus_mj.plants import mujoco as plant_mujoco

    calls = {"n": 0}
    original = plant_mujoco.MujocoPlant.advance

    def failing(self, u):
        calls["n"] += 1
        if calls["n"] == 250:
            raise RuntimeError("simulated actuator fault")
        return original(self, u)

    monkeypatch.setattr(plant_mujoco.MujocoPlant, "advance", failing)
    prepared = prepare("paper-case2-dobc", duration=10)
    result = execute(prepared)
    assert result.status == RunStatus.ERROR and result.metrics.control_steps == 249
    write_recording(tmp_path / "r.rrd", prepared, [("", "DOBC", result, prepared.certificate)])
    assert verify(tmp_path / "r.rrd").returncode == 0
    found = texts(tmp_path / "r.rrd")
    assert "**Status:** error" in found["/summary"]
    times, levels = entity_rows(tmp_path / "r.rrd", "/events", "TextLog:level")
    assert levels[-1] == ["ERROR"] and times[-1] == pytest.approx(result.t[-1])
    _, shown = entity_rows(tmp_path / "r.rrd", "/plots/error/x", "Scalars:scalars")
    assert len(shown) == len(result.t) == 250  # what was simulated before the fault


@pytest.mark.slow
def test_plot_writes_the_paper_style_figures(recorded_run, compared, tmp_path):
    from consensus_mj.io.figures import plot_run_dir

    out = tmp_path / "figs"
    assert plot_run_dir(recorded_run, out, quiet=True) == 0
    for name in ("positions_dobc.png", "disturbance_dobc.png", "error_dobc.png", "paths_dobc.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    cmp_out = tmp_path / "cmp_figs"
    assert plot_run_dir(compared[0], cmp_out, quiet=True) == 0
    assert {p.name for p in cmp_out.iterdir()} == {
        "positions_dobc.png", "disturbance_dobc.png", "error_dobc.png", "paths_dobc.png",
        "positions_open.png", "error_open.png", "paths_open.png", "error_compare.png"}  # no d_hat without the observer


def test_plot_of_a_missing_run_is_one_line(tmp_path):
    from consensus_mj.io.figures import plot_run_dir
    from consensus_mj.io.runread import UnreadableRun

    with pytest.raises(UnreadableRun, match=r"nothing: not a run directory \(no such directory\)$"):
        plot_run_dir(tmp_path / "nothing")


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_connect_without_a_viewer_warns_and_still_writes_the_file(tmp_path):
    prepared = prepare("paper-case2-dobc", plant="ideal", duration=2)
    result = execute(prepared)
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    warnings = write_recording(tmp_path / "r.rrd", prepared, [("", "DOBC", result, prepared.certificate)], connect=url)
    assert warnings == [f"no rerun viewer at {url} (start one with `rerun`); nothing streamed"]
    assert verify(tmp_path / "r.rrd").returncode == 0


def _received_entities(path: Path) -> set:
    """The entities in a receiving server's --save file so far (it grows as data arrives and has no footer)."""
    try:
        return {chunk.entity_path for chunk in RrdReader(path).stream().collect().stream()}
    except Exception:  # noqa: BLE001 - not there yet, or cut mid-chunk while the server writes it
        return set()


def _wait_for_entities(path: Path, expected: set, server: subprocess.Popen) -> None:
    """Wait until the server has written ``expected`` (the condition is the file's content, not a duration)."""
    deadline = time.monotonic() + 60
    while not expected <= _received_entities(path):
        assert server.poll() is None, "the receiving server exited"
        assert time.monotonic() < deadline, f"the server received {_received_entities(path)}, not {expected}"
        with pytest.raises(subprocess.TimeoutExpired):
            server.wait(timeout=0.1)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the receiving server's --save file
def test_connect_streams_to_a_running_viewer(tmp_path):
    from consensus_mj.io.recording import viewer_reachable

    port = _free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([str(RERUN), "--port", str(port), "--save", str(received)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env={**os.environ, "RERUN_ANALYTICS": "0"})
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    try:
        deadline = time.monotonic() + 30
        while not viewer_reachable(url, timeout=0.2):
            with pytest.raises(subprocess.TimeoutExpired):  # waits on the server: fails at once if it exited
                server.wait(timeout=0.1)
            assert time.monotonic() < deadline, "rerun server did not start"
        prepared = prepare("paper-case2-dobc", plant="ideal", duration=2)
        result = execute(prepared)
        # No file: the stream only (flushed before write_recording returns).
        assert write_recording(None, prepared, [("", "DOBC", result, prepared.certificate)], connect=url) == []
        _wait_for_entities(received, {"/world/agents", "/plots/error/x", "/comm/summary", "/summary"}, server)
    finally:
        server.kill()  # what it received is on disk: its own shutdown (which can take long under load) is not tested
        server.wait(timeout=30)


def test_blueprint_holds_the_review_views():
    import rerun.blueprint as rrb

    from consensus_mj.io.recording import build_blueprint

    def names(part) -> list:
        found = [(type(part).__name__, getattr(part, "origin", None), getattr(part, "name", None))]
        for child in getattr(part, "contents", None) or []:
            found += names(child)
        return found

    blueprint = build_blueprint([("", "DOBC")], ("x", "y"), n_agents=4, videos={""}, duration=20.0)
    views = names(blueprint.root_container)
    origins = {str(origin) for _, origin, _ in views if origin is not None}
    for origin in ("world", "video", "summary", "conditions", "comm", "events", "plots/estimation_error/x",
                   "plots/estimation_error/y", "plots/estimation_error_log10", "plots/error_log10",
                   "plots/control_effort/speed", "plots/control_effort/at_limit", "plots/position/x"):
        assert origin in origins, origin
    assert "plots/error_norms" not in origins  # 4 agents: the tracking-error tab shows each of them and the rms
    compare_ = build_blueprint([("dobc/", "DOBC"), ("open/", "law (7) without observer")], ("x",), n_agents=4,
                               title="DOBC vs open: 16.4x smaller rms (0.0132 vs 0.218 m after the transient)")
    parts = names(compare_.root_container)
    origins = {str(origin) for _, origin, _ in parts if origin is not None}
    assert {"compare/summary", "compare/error/x", "compare/error_log10", "dobc/world", "open/world", "open/summary",
            "open/conditions", "dobc/plots/disturbance/x"} <= origins
    # The open run has no observer: no d_hat views of it; tab names are short.
    assert not {"open/plots/disturbance/x", "open/plots/estimation_error_log10"} & origins
    tabs = [str(name) for kind, _, name in parts if kind == "Vertical" and name is not None]
    assert tabs[0].startswith("DOBC vs open: 16.4x smaller rms") and "open tracking error" in tabs
    assert max(len(t) for t in tabs[1:]) <= 25
    big = build_blueprint([("", "DOBC")], ("x", "y"), n_agents=1000)
    big_views = names(big.root_container)
    assert ("TextDocumentView", "comm/summary") in {(k, str(o)) for k, o, _ in big_views}  # no hairball
    assert isinstance(blueprint, rrb.Blueprint)


def test_recording_holds_the_new_entities(recorded_run):
    found = entities(recorded_run / "recording.rrd")
    for entity in ("/plots/estimation_error/x", "/plots/estimation_error_log10", "/plots/error_norms", "/world/leader_pin"):
        assert entity in found, entity
    with np.load(recorded_run / "trajectory.npz") as data:
        err = data["d"] - data["d_hat"]
    _, values = entity_rows(recorded_run / "recording.rrd", "/plots/estimation_error/y", "Scalars:scalars")
    np.testing.assert_allclose(np.array(values)[:, 4], np.sqrt(np.mean(err[:, :, 1] ** 2, axis=1)), rtol=1e-6, atol=1e-12)


def test_wheeled_robots_are_drawn_as_boxes_turning_with_their_heading(tmp_path):
    prepared = prepare("diffdrive-team", duration=1)
    result = execute(prepared)
    assert result.heading is not None
    write_recording(tmp_path / "r.rrd", prepared, [("", "DOBC", result, prepared.certificate)])
    _, quaternions = entity_rows(tmp_path / "r.rrd", "/world/agents", "Boxes3D:quaternions")
    last = np.array(quaternions[-1])  # xyzw of each robot at the end: a yaw about z
    np.testing.assert_allclose(last[:, 3], np.cos(result.heading[-1] / 2), atol=1e-6)
    assert "not covered: differential-drive robot" in texts(tmp_path / "r.rrd")["/summary"]


@pytest.mark.slow
def test_render_writes_a_decodable_video_into_a_valid_recording(tmp_path):
    av = pytest.importorskip("av")
    from consensus_mj.io.recording import add_videos
    from consensus_mj.io.video import render_videos

    require_gl()
    prepared = prepare("paper-case2-dobc", duration=2)
    plant = make_plant(prepared)
    result = execute(prepared, plant=plant)
    out = write_run_dir(tmp_path / "run", {"": result}, model_xml=plant.model_xml)
    render_videos(out, size=(160, 90), fps=10)
    with av.open(str(out / "video.mp4")) as container:
        stream = container.streams.video[0]
        frames = list(container.decode(stream))
        assert stream.codec_context.name == "h264" and (stream.width, stream.height) == (160, 90)
    assert len(frames) == 21  # t = 0, 0.1, ..., 2.0 s
    assert frames[0].format.name == "yuv420p"
    runs = [("", "DOBC", result, prepared.certificate)]
    write_recording(out / "recording.rrd", prepared, runs, videos={"": out / "video.mp4"})
    times, _ = entity_rows(out / "recording.rrd", "/video", "VideoFrameReference:timestamp")
    np.testing.assert_allclose(times, np.arange(21) * 0.1, atol=1e-6)
    assert verify(out / "recording.rrd").returncode == 0
    # consensus-mj render on an existing run: the recording keeps its data and gets the video.
    write_recording(out / "recording.rrd", prepared, runs)
    assert "/video" not in entities(out / "recording.rrd")
    add_videos(out / "recording.rrd", {"": out / "video.mp4"})
    assert {"/video", "/plots/error/x", "/summary"} <= entities(out / "recording.rrd")
    assert verify(out / "recording.rrd").returncode == 0


def test_render_without_gl_is_one_line(monkeypatch):
    from consensus_mj.io.video import RenderFailed, probe

    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    with pytest.raises(RenderFailed) as failed:
        probe()
    assert "\n" not in str(failed.value) and "MUJOCO_GL" in str(failed.value)


# ------------------------------------------------------------- the command line (being rewritten) --



def test_no_record_skips_the_file(tmp_path):
    from consensus_mj.cli import main

    assert main(["run", "paper-case2-dobc", "--duration", "1", "--no-record", "--out", str(tmp_path / "o")]) == 0
    assert not (tmp_path / "o" / "recording.rrd").exists()



def test_cli_compare_holds_both_runs(tmp_path):
    from consensus_mj.cli import main

    out = tmp_path / "cmp"
    assert main(["compare", "paper-case2-dobc", "--duration", "10", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["runs"]) == {"dobc", "open"} and metrics["dobc_improvement"] > 1.0
    found = entities(out / "recording.rrd")
    assert {"/dobc/world/agents", "/open/world/agents", "/dobc/plots/error/x", "/open/plots/error/x"} <= found
    assert "law (7), no observer" in texts(out / "recording.rrd")["/open/summary"]
    assert verify(out / "recording.rrd").returncode == 0


def _start(args, cwd):
    return subprocess.Popen([sys.executable, "-m", "consensus_mj", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)



@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_mid_run_leaves_valid_files(tmp_path, sig, code):
    out = tmp_path / "sig"
    # Stored at 10 Hz so that the interrupted recording stays small (rrd verify is slow on big files).
    path = tmp_path / "long.toml"
    path.write_text((scenarios_dir() / "paper-case2-dobc.toml").read_text() + "\n[recording]\nrate = 10.0\n")
    proc = _start(["-v", "run", str(path), "--duration", "600", "--out", str(out)], tmp_path)
    assert proc.stderr is not None
    for line in proc.stderr:  # the loop runs once the plant is built (the stages of -v)
        if "info: plant" in line:
            break
    else:
        raise AssertionError("the run never reached its loop")
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted"
    assert 0 < metrics["simulated_time"] < 600
    with np.load(out / "trajectory.npz") as data:
        assert data["t"][-1] == pytest.approx(metrics["simulated_time"])
    assert verify(out / "recording.rrd").returncode == 0
    assert not list(out.glob(".*tmp"))



def test_exception_in_the_loop_keeps_valid_files(tmp_path, monkeypatch):
    from consensus_mj.cli import main
    from consensus_mj.plants import mujoco as plant_mujoco

    calls = {"n": 0}
    original = plant_mujoco.MujocoPlant.advance

    def failing(self, u):
        calls["n"] += 1
        if calls["n"] == 250:
            raise RuntimeError("simulated actuator fault")
        return original(self, u)

    monkeypatch.setattr(plant_mujoco.MujocoPlant, "advance", failing)
    out = tmp_path / "err"
    assert main(["run", "paper-case2-dobc", "--duration", "10", "--out", str(out)]) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "error" and metrics["control_steps"] == 249
    assert "simulated actuator fault" in metrics["events"][-1]["text"]
    assert verify(out / "recording.rrd").returncode == 0



def test_cli_plot_writes_the_paper_style_figures(recorded_run, tmp_path):
    from consensus_mj.cli import main

    out = tmp_path / "figs"
    assert main(["plot", str(recorded_run), "--out", str(out)]) == 0
    for name in ("positions_dobc.png", "disturbance_dobc.png", "error_dobc.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000



def test_cli_plot_of_a_missing_run_is_one_line(tmp_path, capsys):
    from consensus_mj.cli import main

    assert main(["plot", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing: not a run directory (no such directory)" in err



@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the receiving server's --save file
def test_cli_connect_streams_to_a_running_viewer(tmp_path):
    from consensus_mj.cli import main
    from consensus_mj.io.recording import viewer_reachable

    port = _free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([str(RERUN), "--port", str(port), "--save", str(received)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env={**os.environ, "RERUN_ANALYTICS": "0"})
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + 30
        while not viewer_reachable(url, timeout=0.2):
            with pytest.raises(subprocess.TimeoutExpired):  # waits on the server: fails at once if it exited
                server.wait(timeout=0.1)
            assert time.monotonic() < deadline, "rerun server did not start"
        out = tmp_path / "run"
        # The stream is flushed before the command returns: nothing to wait for.
        assert main(["run", "paper-case2-dobc", "--duration", "2", "--no-record", "--connect", url, "--out", str(out)]) == 0
        assert not (out / "recording.rrd").exists()
        _wait_for_entities(received, {"/world/agents", "/plots/error/x", "/comm/edges"}, server)
    finally:
        server.kill()
        server.wait(timeout=30)



def test_cli_connect_without_a_viewer_warns_and_still_writes_the_file(tmp_path, capsys):
    from consensus_mj.cli import main

    out = tmp_path / "run"
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    assert main(["run", "paper-case2-dobc", "--duration", "2", "--connect", url, "--out", str(out)]) == 0
    assert f"no rerun viewer at {url}" in capsys.readouterr().err
    assert verify(out / "recording.rrd").returncode == 0



def test_cli_render_writes_a_decodable_video_into_a_valid_recording(tmp_path):
    av = pytest.importorskip("av")
    from consensus_mj.cli import main

    out = tmp_path / "run"
    assert main(["run", "paper-case2-dobc", "--duration", "2", "--out", str(out), "--render", "--render-size", "160x90",
                 "--render-fps", "10"]) == 0
    with av.open(str(out / "video.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) == 21
    (out / "video.mp4").unlink()
    assert main(["render", str(out), "--render-size", "160x90", "--render-fps", "10"]) == 0
    with av.open(str(out / "video.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) == 21
    assert {"/video", "/plots/error/x"} <= entities(out / "recording.rrd")
    assert verify(out / "recording.rrd").returncode == 0



def test_cli_render_without_gl_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    from consensus_mj.cli import main

    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    assert main(["run", "paper-case2-dobc", "--duration", "1", "--render", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--render" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("cut", ["half", "footer"])
def test_cli_render_of_a_truncated_recording_is_one_line_and_renders_nothing(tmp_path, capsys, cut):
    """The recording is read before any frame is rendered: no video.mp4 is left beside a recording it cannot join."""
    from consensus_mj.cli import main

    out = tmp_path / "run"
    assert main(["run", "paper-case2-dobc", "--duration", "1", "-q", "--out", str(out)]) == 0
    data = (out / "recording.rrd").read_bytes()
    (out / "recording.rrd").write_bytes(data[: len(data) // 2] if cut == "half" else data[:-40])
    capsys.readouterr()
    assert main(["render", str(out), "--render-size", "160x90", "--render-fps", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{out / 'recording.rrd'}: cannot read the recording" in err, err
    assert not list(out.glob("video*.mp4"))
