"""Rerun recordings: content read back, blueprint, validity after faults."""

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

from consensus_mj.cli import main
from consensus_mj.resources import scenarios_dir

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


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "RERUN_ANALYTICS": "0"})


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run"
    assert main(["run", "paper-case2-dobc", "--duration", "20", "--out", str(out)]) == 0
    return out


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
    times, edges = entity_rows(recorded_run / "recording.rrd", "/comm/graph", "GraphEdges:edges")
    # Period 5 s over a 20 s run: the switch at 20 s acts on the last sample.
    np.testing.assert_allclose(times, [0.0, 5.0, 10.0, 15.0, 20.0], atol=1e-9)
    metrics = json.loads((recorded_run / "metrics.json").read_text())
    switch_times = [e["t"] for e in metrics["events"] if e["text"].startswith("switch")]
    np.testing.assert_allclose(times[1:], switch_times, atol=1e-9)
    # Mode a at t = 0: agent 3 is pinned, so the leader (node 0) feeds node 3.
    first = {(e["first"], e["second"]) for e in edges[0]}  # (sender, receiver)
    assert ("0", "3") in first and ("2", "1") in first  # a_12 > 0: agent 1 reads agent 2


def test_blueprint_and_content_are_there(recorded_run):
    path = recorded_run / "recording.rrd"
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert len(list(reader.store(store=reader.blueprints()[0]).stream())) > 0
    found = entities(path)
    for entity in ("/world/agents", "/world/leader", "/world/leader_path", "/world/trails", "/world/wind", "/world/floor",
                   "/plots/position/x", "/plots/disturbance/y", "/plots/error/y",
                   "/plots/leader_velocity/x", "/comm/graph", "/events", "/summary"):
        assert entity in found, entity
    _, summary = entity_rows(path, "/summary", "TextDocument:text")
    assert summary == []  # static only
    assert verify(path).returncode == 0


def test_summary_holds_results_and_verdict_and_conditions_hold_the_bounds(recorded_run):
    texts = {}
    for chunk in RrdReader(recorded_run / "recording.rrd").store().stream():
        if chunk.entity_path in ("/summary", "/conditions"):
            text = chunk.to_record_batch().column("TextDocument:text").to_pylist()[0]
            texts[chunk.entity_path] = text[0] if isinstance(text, list) else text
    assert "Verdict:** proven" in texts["/summary"] and "rms x - x0 after" in texts["/summary"]
    assert "14.57" in texts["/conditions"] and "2.218" in texts["/conditions"] and "sampled-data" in texts["/conditions"]
    assert len(texts["/summary"].splitlines()) <= 22  # fits the default pane (checked by eye in the viewer)


def test_no_record_skips_the_file(tmp_path):
    assert main(["run", "paper-case2-dobc", "--duration", "1", "--no-record", "--out", str(tmp_path / "o")]) == 0
    assert not (tmp_path / "o" / "recording.rrd").exists()


def test_compare_holds_both_runs(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "paper-case2-dobc", "--duration", "10", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["runs"]) == {"dobc", "open"}
    assert metrics["runs"]["dobc"]["dobc"] is True and metrics["runs"]["open"]["dobc"] is False
    assert metrics["dobc_improvement"] > 1.0
    found = entities(out / "recording.rrd")
    assert {"/dobc/world/agents", "/open/world/agents", "/dobc/plots/error/x", "/open/plots/error/x"} <= found
    with np.load(out / "trajectory_dobc.npz") as a, np.load(out / "trajectory_open.npz") as b:
        np.testing.assert_array_equal(a["x"][0], b["x"][0])  # identical initial conditions
        np.testing.assert_array_equal(a["d"][0], b["d"][0])  # and disturbances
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
    proc = _start(["run", str(path), "--duration", "6000", "--out", str(out)], tmp_path)
    line = proc.stdout.readline()
    assert "simulating" in line
    time.sleep(1.5)  # well inside the 6000 s run
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted"
    assert 0 < metrics["simulated_time"] < 6000
    with np.load(out / "trajectory.npz") as data:
        assert data["t"][-1] == pytest.approx(metrics["simulated_time"])
    assert verify(out / "recording.rrd").returncode == 0
    assert not list(out.glob(".*tmp"))


def test_exception_in_the_loop_keeps_valid_files(tmp_path, monkeypatch):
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


def test_plot_writes_the_paper_style_figures(recorded_run, tmp_path):
    out = tmp_path / "figs"
    assert main(["plot", str(recorded_run), "--out", str(out)]) == 0
    for name in ("positions_dobc.png", "disturbance_dobc.png", "error_dobc.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plot_of_a_missing_run_is_one_line(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing: not a run directory (no such directory)" in err


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the receiving server's --save file
def test_connect_streams_to_a_running_viewer(tmp_path):
    port = _free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([str(RERUN), "--port", str(port), "--save", str(received)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env={**os.environ, "RERUN_ANALYTICS": "0"})
    try:
        from consensus_mj.io.recording import viewer_reachable

        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.time() + 30
        while not viewer_reachable(url, timeout=0.2):
            assert time.time() < deadline and server.poll() is None, "rerun server did not start"
            time.sleep(0.2)
        out = tmp_path / "run"
        assert main(["run", "paper-case2-dobc", "--duration", "2", "--no-record", "--connect", url, "--out", str(out)]) == 0
        assert not (out / "recording.rrd").exists()
        time.sleep(1.0)
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(timeout=30)
    # The server's --save file has no footer: read it eagerly.
    found = {chunk.entity_path for chunk in RrdReader(received).stream().collect().stream()}
    assert {"/world/agents", "/plots/error/x", "/comm/graph"} <= found


def test_connect_without_a_viewer_warns_and_still_writes_the_file(tmp_path, capsys):
    out = tmp_path / "run"
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    assert main(["run", "paper-case2-dobc", "--duration", "2", "--connect", url, "--out", str(out)]) == 0
    assert f"no rerun viewer at {url}" in capsys.readouterr().err
    assert verify(out / "recording.rrd").returncode == 0


def test_blueprint_holds_the_review_views():
    import rerun.blueprint as rrb

    from consensus_mj.io.recording import build_blueprint

    def names(part) -> list:
        found = [(type(part).__name__, getattr(part, "origin", None))]
        for child in getattr(part, "contents", None) or []:
            found += names(child)
        return found

    blueprint = build_blueprint([("", "DOBC")], ("x", "y"), n_agents=4, bounds=(np.zeros(2), np.ones(2)), videos={""})
    views = names(blueprint.root_container)
    origins = {str(origin) for _, origin in views if origin is not None}
    for origin in ("world", "video", "summary", "comm", "events", "plots/estimation_error/x", "plots/estimation_error/y",
                   "plots/estimation_error_log10", "plots/error_norms", "plots/error_norms_log10", "plots/position/x"):
        assert origin in origins, origin
    compare = build_blueprint([("dobc/", "DOBC"), ("open/", "open")], ("x",), n_agents=4)
    origins = {str(origin) for _, origin in names(compare.root_container) if origin is not None}
    assert {"compare/error/x", "compare/error_log10", "dobc/world", "open/world", "open/summary"} <= origins
    assert isinstance(blueprint, rrb.Blueprint)


def test_recording_holds_the_new_entities(recorded_run):
    found = entities(recorded_run / "recording.rrd")
    for entity in ("/plots/estimation_error/x", "/plots/estimation_error_log10", "/plots/error_norms", "/world/leader_pin"):
        assert entity in found, entity
    with np.load(recorded_run / "trajectory.npz") as data:
        err = data["d"] - data["d_hat"]
    _, values = entity_rows(recorded_run / "recording.rrd", "/plots/estimation_error/y", "Scalars:scalars")
    np.testing.assert_allclose(np.array(values)[:, 4], np.sqrt(np.mean(err[:, :, 1] ** 2, axis=1)), rtol=1e-6, atol=1e-12)


def test_render_writes_a_decodable_video_into_a_valid_recording(tmp_path):
    av = pytest.importorskip("av")
    from consensus_mj.io.video import RenderFailed, probe

    try:
        probe()
    except RenderFailed as error:
        pytest.skip(str(error))
    out = tmp_path / "run"
    assert main(["run", "paper-case2-dobc", "--duration", "2", "--out", str(out), "--render", "--render-size", "160x90",
                 "--render-fps", "10"]) == 0
    with av.open(str(out / "video.mp4")) as container:
        stream = container.streams.video[0]
        frames = list(container.decode(stream))
        assert stream.codec_context.name == "h264" and (stream.width, stream.height) == (160, 90)
    assert len(frames) == 21  # t = 0, 0.1, ..., 2.0 s
    assert frames[0].format.name == "yuv420p"
    times, _ = entity_rows(out / "recording.rrd", "/video", "VideoFrameReference:timestamp")
    np.testing.assert_allclose(times, np.arange(21) * 0.1, atol=1e-6)
    assert verify(out / "recording.rrd").returncode == 0
    # consensus-mj render on the existing run: same frames again, the recording keeps its data and gets the video.
    (out / "video.mp4").unlink()
    assert main(["render", str(out), "--render-size", "160x90", "--render-fps", "10"]) == 0
    with av.open(str(out / "video.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) == 21
    assert {"/video", "/plots/error/x"} <= entities(out / "recording.rrd")
    assert verify(out / "recording.rrd").returncode == 0


def test_render_without_gl_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    assert main(["run", "paper-case2-dobc", "--duration", "1", "--render", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--render" in err
    assert not (tmp_path / "o").exists()
