"""What the recording draws: the graph's edges, the camera, the modelled floor, wheeled videos, failed renders."""

import json
from pathlib import Path

import numpy as np
import pytest

from consensus_mj import load_scenario
from consensus_mj.io.scene import (GRAPH_MAX_DRAWN, dashes, edge_clearance, follow_camera, graph_facts, graph_layout,
                                   mode_edges, vertical_markers)
from consensus_mj.model.topology import Graph
from consensus_mj.resources import bundled_scenario_names
from consensus_mj.spec.setup import realize
from conftest import require_gl


def _edges(graph: Graph):
    layout = graph_layout(graph.n_agents)
    agents, pins = mode_edges(layout, graph)
    pairs = sorted(set(zip(graph.senders.tolist(), graph.receivers.tolist(), strict=True)))
    ends = [(1 + s, 1 + r) for s, r in pairs] + [(0, 1 + int(i)) for i in np.flatnonzero(graph.pinning > 0)]
    return layout, agents + pins, ends


@pytest.mark.parametrize("name", bundled_scenario_names())
def test_no_edge_passes_through_a_node_that_is_not_its_endpoint(name):
    setup = realize(load_scenario(name))
    if setup.scenario.agents > GRAPH_MAX_DRAWN:
        pytest.skip("summarized, not drawn")
    for graph in setup.graphs:
        layout, paths, ends = _edges(graph)
        for path, endpoints in zip(paths, ends, strict=True):
            assert edge_clearance(path, layout, endpoints) > 1.5 * layout.node_radius, (graph.name, endpoints)
        # The leader is outside the agents' circle; every pinning edge stays outside it until its agent.
        assert np.linalg.norm(layout.nodes[0]) > layout.circle + 2 * layout.node_radius


def test_a_complete_graph_of_the_largest_drawn_team_touches_no_other_node():
    n = GRAPH_MAX_DRAWN
    receivers, senders = np.nonzero(~np.eye(n, dtype=bool))
    graph = Graph(n_agents=n, receivers=receivers, senders=senders, weights=np.ones(len(receivers)), pinning=np.ones(n))
    layout, paths, ends = _edges(graph)
    assert min(edge_clearance(p, layout, e) for p, e in zip(paths, ends, strict=True)) > 1.5 * layout.node_radius
    # Reciprocal edges are drawn apart.
    forward, backward = paths[ends.index((1, 26))], paths[ends.index((26, 1))]
    assert np.max(np.linalg.norm(forward - backward[::-1], axis=1)) > layout.node_radius


def test_graph_facts_of_a_chain():
    # 1 pinned, 2 reads 1, 3 reads 2: depth 3; agent 4 reads nobody and is not pinned.
    graph = Graph(n_agents=4, receivers=np.array([1, 2]), senders=np.array([0, 1]), weights=np.ones(2),
                  pinning=np.array([1.0, 0, 0, 0]))
    facts = graph_facts(graph)
    assert (facts.pinned, facts.edges, facts.depth, facts.unreachable) == (1, 2, None, 1)
    graph = Graph(n_agents=3, receivers=np.array([1, 2]), senders=np.array([0, 1]), weights=np.ones(2),
                  pinning=np.array([1.0, 0, 0]))
    assert graph_facts(graph).depth == 3 and graph_facts(graph).in_degree == (0, 1.0, 1)


def test_dashes_cover_the_path_with_gaps():
    path = np.array([[0.0, 0.0], [10.0, 0.0]])
    cut = dashes(path, 1.0, 0.5)
    assert len(cut) == 7 and cut[0][0].tolist() == [0.0, 0.0] and cut[1][0].tolist() == [1.5, 0.0]


def test_markers_are_vertical_lines_broken_between():
    t, values = vertical_markers([5.0, 10.0], -3.0, 1.0)
    assert t.tolist() == pytest.approx([5.0, 5.0 + 1e-9, 5.0 + 2e-9, 10.0, 10.0 + 1e-9, 10.0 + 2e-9])
    assert values[:2].tolist() == [-3.0, 1.0] and np.isnan(values[2])


def test_the_camera_frames_the_box_in_both_panes():
    from consensus_mj.io.scene import CAMERA_FOV_Y, look_rotation

    low, high = np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 0.0]]), np.array([[4.0, 1.0, 0.5], [10.5, 10.5, 0.5]])
    for aspect in (1.7, 0.85):
        eye, target = follow_camera(low, high, np.array([0.0, 0.01]), aspect=aspect, margin=0.0, min_extent=0.0)
        np.testing.assert_allclose(target[1], [10.25, 10.25, 0.25])  # the centre follows at once
        rotation = look_rotation(eye, target)
        # Project the box corners of frame 0: all inside the field of view.
        corners = np.array([[x, y, z] for x in (0, 4) for y in (0, 1) for z in (0, 0.5)], dtype=float)
        camera = (corners - eye[0]) @ rotation[0]  # x right, y down, z forward
        tan = np.tan(CAMERA_FOV_Y / 2)
        assert np.all(np.abs(camera[:, 1] / camera[:, 2]) <= tan * 1.001)
        assert np.all(np.abs(camera[:, 0] / camera[:, 2]) <= tan * aspect * 1.001)
        assert np.max(np.abs(camera[:, 0] / camera[:, 2])) > 0.5 * tan * aspect  # and fills it


def test_the_modelled_estimation_floor_is_the_measured_one():
    from consensus_mj.io.recording import estimation_floor
    from consensus_mj.sim.pipeline import execute, prepare

    prepared = prepare("paper-case2-dobc", duration=40.0)
    result = execute(prepared)
    measured = result.metrics.disturbance.rms_estimation_error_after_transient
    floor = estimation_floor(prepared.setup, result)
    assert floor is not None and measured is not None
    assert floor == pytest.approx(measured, rel=0.05)  # m/kv x0'': 0.0146 against 0.0147 m/s
    ideal = prepare("paper-case2-dobc", duration=2.0, plant="ideal")
    assert estimation_floor(ideal.setup, execute(ideal)) is None


def test_a_failed_render_keeps_the_recording_and_the_status(tmp_path, monkeypatch):
    from consensus_mj.cli import main
    from consensus_mj.io import video

    monkeypatch.setattr(video, "probe", lambda: None)

    def fail(*args, **kwargs):
        raise video.RenderFailed("no GL here")

    monkeypatch.setattr(video, "render_videos", fail)
    out = tmp_path / "run"
    assert main(["run", "paper-case2-dobc", "--duration", "1", "--render", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok" and (out / "recording.rrd").is_file() and not (out / "video.mp4").exists()
    warning = [e["text"] for e in metrics["events"] if e["kind"] == "warning"]
    assert warning == ["rendering failed, no video: no GL here"]


@pytest.mark.slow
def test_a_wheeled_run_renders_with_its_overlay(tmp_path):
    av = pytest.importorskip("av")
    from consensus_mj.cli import main

    require_gl()
    out = tmp_path / "dd"
    assert main(["run", "diffdrive-team", "--duration", "1", "--render", "--render-size", "320x180", "--render-fps", "5",
                 "--out", str(out)]) == 0
    with av.open(str(out / "video.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]
    assert len(frames) == 6  # t = 0, 0.2, ..., 1.0 s
    # The overlay's text (white on a dark box) in the top-left corner; the floor there is a darker grey (below 80).
    corner = frames[-1][:40, :120].astype(int)
    assert (corner.min(axis=2) > 160).sum() > 30
    assert main(["render", str(out), "--render-size", "320x180", "--render-fps", "5"]) == 0  # replayed again


def _rows(settling: list[float | None], rms: list[float], estimation: list[float]):
    from consensus_mj.core.enums import RunStatus
    from consensus_mj.sim.sweep import SweepRow

    return [SweepRow(values=(), seed=i + 1, status=RunStatus.OK, rms_after_transient=r, max_abs_after_transient=3 * r,
                     settling_time=s, rms_estimation_error=e)
            for i, (s, r, e) in enumerate(zip(settling, rms, estimation, strict=True))]


def test_the_worst_run_says_its_rank_the_percentiles_and_why():
    from consensus_mj.io.markdown import _sweep_lines
    from consensus_mj.io.sweepdir import worst_point, worst_rank
    from consensus_mj.spec.points import plan_points

    scenario = load_scenario("paper-case2-dobc")
    plan = plan_points("1-4")
    rows = _rows([30.5, 32.4, 30.9, 31.0], [0.011, 0.0154, 0.0117, 0.012], [0.0147] * 4)
    rank = worst_rank(worst_point(scenario, plan, rows), rows)
    assert (rank.rank, rank.runs, rank.value) == (1, 4, 0.0154) and rank.point == "point 1, seed 2"
    assert rank.p50 == pytest.approx(np.percentile([0.011, 0.0154, 0.0117, 0.012], 50))
    assert "settles into the 0.05 m band at 32.4 s" in rank.why[0] and "after the evaluation window opens at 30 s" in rank.why[0]
    assert _sweep_lines(rank)[0].startswith("**Sweep:** worst of 4 runs by rms_after_transient (point 1, seed 2)")
    never = _rows([30.5, None], [0.011, 0.02], [0.0147] * 2)
    assert "never stays inside" in worst_rank(worst_point(scenario, plan_points("1-2"), never), never).why[0]


def test_sweep_histograms_mark_percentiles_worst_and_bounds_and_state_a_constant(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from consensus_mj.io.figures import plot_sweep_dir
    from consensus_mj.io.sweepout import format_runs_csv
    from consensus_mj.resources import scenarios_dir

    rows = _rows([30.5, 32.4, 30.9, 31.0], [0.011, 0.0154, 0.0117, 0.012], [0.0147, 0.0147 + 5e-9, 0.0147, 0.0147])
    (tmp_path / "runs.csv").write_text(format_runs_csv((), rows, compare=False))
    (tmp_path / "scenario.toml").write_bytes((scenarios_dir() / "paper-case2-dobc.toml").read_bytes())
    from consensus_mj.io import figures

    texts, lines = {}, {}
    original = figures._save

    def capture(fig, path):
        ax = fig.axes[0]
        texts[Path(path).name] = [t.get_text() for t in ax.texts] + [ax.get_xlabel()]
        lines[Path(path).name] = [line.get_label() for line in ax.get_lines()]
        return original(fig, path)

    monkeypatch.setattr(figures, "_save", capture)
    assert plot_sweep_dir(tmp_path, quiet=True) == 0
    rms = lines["hist_rms_after_transient.png"]
    assert any(label.startswith("p50 ") for label in rms) and any(label.startswith("p95 ") for label in rms)
    assert "worst run 0.0154 m" in rms and "regression bound max_rms_after_transient = 0.0166 m" in rms
    assert texts["hist_rms_after_transient.png"][-1] == "rms |x - x0| after the transient [m]"
    constant = texts["hist_rms_estimation_error.png"][0]
    assert constant.startswith("constant over the 4 runs:\n0.0147 m/s") and "max_disturbance_rms = 0.0185 m/s" in constant
