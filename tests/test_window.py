"""Numbers that mean what they say: the window against settling, --set on every command, the network's account,
the estimate views of every law that estimates, unproven points kept out of the statistics, limit messages."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from consensus_mj import load_scenario, simulate
from consensus_mj.core.enums import EventKind, RunStatus
from consensus_mj.io.recording_network import loss_series, network_account
from consensus_mj.io.sweepout import summary, window_line, window_summary
from consensus_mj.sim.results import LinkCounts, NetworkMetrics
from consensus_mj.sim.sweep import SweepRow
from test_recording import entities, texts


@pytest.fixture(scope="module")
def ideal_run():
    """The paper case on the ideal plant, every control sample stored: it settles at 30.88 s, after its window opens."""
    return simulate("paper-case2-dobc", plant="ideal")


def test_rms_after_settling_is_the_rms_from_the_settling_time_on(ideal_run):
    tr = ideal_run.metrics.tracking
    error = ideal_run.x - ideal_run.x_ref[:, None, :]
    after = ideal_run.t >= tr.settling_time - 1e-9
    assert tr.settling_time == pytest.approx(30.88)
    assert tr.rms_after_settling == pytest.approx(float(np.sqrt(np.mean(error[after] ** 2))), rel=1e-12)
    inside = np.abs(error[after]).max()
    assert inside < tr.settling_tolerance <= np.abs(error[ideal_run.t < tr.settling_time - 1e-9][-1]).max()


def test_a_run_that_settles_after_its_window_opens_says_so_and_a_later_window_does_not(ideal_run):
    late = [e for e in ideal_run.events if e.kind == EventKind.WARNING and "settles" in e.text]
    assert len(late) == 1 and late[0].t == pytest.approx(30.88)
    assert "after the evaluation window opens at 30 s" in late[0].text and "--set transient=31" in late[0].text
    later = simulate(load_scenario("paper-case2-dobc").with_values({"transient": 45.0}), plant="ideal")
    assert later.metrics.transient_s == 45.0
    assert not [e for e in later.events if "settles" in e.text]
    assert later.metrics.tracking.rms_after_transient < 0.2 * ideal_run.metrics.tracking.rms_after_transient


def _row(seed: int, rms: float, settle: float | None, *, proven: bool = True) -> SweepRow:
    return SweepRow(values=(), seed=seed, status=RunStatus.OK, rms_after_transient=rms, settling_time=settle,
                    rms_after_settling=rms / 2, proven=proven)


def test_the_sweep_window_says_which_runs_settle_after_it_and_unproven_rows_stay_out():
    rows = [_row(1, 0.01, 29.0), _row(2, 0.02, 33.4), _row(3, 0.03, None), _row(4, 5.0, 50.0, proven=False)]
    window = window_summary(rows, 30.0)
    assert window == {"start_s": 30.0, "slowest_settling_s": 33.4, "settled_after_start": 1, "never_settled": 1}
    line = window_line(window, runs=3)
    assert "1 of 3 run(s) settle after it (slowest at 33.40 s)" in line and "--set transient=34" in line
    assert window_line(window_summary(rows[:1], 30.0), runs=1).strip() == \
        "window from 30 s, after every run settled (slowest at 29.00 s)"
    stats = summary(rows, (), compare=False)["overall"]
    assert stats["unproven"] == 1 and stats["metrics"]["rms_after_transient"]["max"] == 0.03  # 5.0 is not pooled


def test_network_account_and_the_worst_links():
    links = [LinkCounts("0->1", 100, 1, 100), LinkCounts("2->1", 100, 7, 100), LinkCounts("1->2", 50, 2, 50)]
    net = NetworkMetrics(delay_steps=1, delay_s=0.01, loss_rate=0.02, position_noise=0.0, messages_sent=250,
                         messages_lost=10, messages_delayed=250, realized_loss_rate=0.04, per_link=links)
    assert network_account(net) == ("network: 10 of 250 messages lost (4.00%; loss 0.02 configured); most lossy links "
                                    "2->1 7.00%, 1->2 4.00%, 0->1 1.00%; every delivered message 1 control period(s) "
                                    "(0.01 s) late")
    lost = np.array([[0, 0, 0], [1, 7, 2]])
    sent = np.array([[50, 50, 25], [100, 100, 50]])
    series = loss_series(lost, sent, ["0->1", "2->1", "1->2"], worst=2)
    assert series.links == [1, 2] and series.labels[1] == "link 2->1: 7.00% lost (the most lossy)"
    np.testing.assert_allclose(series.values[-1], [10 / 250, 0.07, 0.04])


@pytest.mark.slow
def test_an_eso_recording_shows_its_estimate_against_the_wind(tmp_path):
    """The ESO estimates the disturbance: its run has the disturbance and estimation views, and says none is missing."""
    run = simulate(load_scenario("paper-case2-dobc").with_values({"controller.law": "eso"}), plant="ideal", duration=4.0)
    assert np.abs(run.d_hat).max() > 0.1
    path = run.recording(tmp_path / "eso.rrd")
    found = entities(path)
    assert {"/plots/disturbance/x", "/plots/estimation_error/x", "/plots/estimation_error_log10"} <= found
    shown = texts(path)
    assert "no observer" not in shown["/summary"] and "extended-state observer: both poles at -10 rad/s" in \
        shown["/conditions"]


def test_run_takes_set_and_names_it_in_errors_and_provenance(tmp_path):
    done = run_cli("run", "paper-case2-dobc", "--plant", "ideal", "--duration", "4", "--set", "transient=3",
                   "--set", "controller.gamma=1.5", "--no-record", "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / "runs" / "paper-case2-dobc" / "metrics.json").read_text())
    assert metrics["transient_s"] == 3.0 and metrics["gamma"] == 1.5
    assert metrics["provenance"]["overrides"]["set"] == ["transient=3", "controller.gamma=1.5"]
    many = run_cli("run", "--set", "controller.gamma=1,2", cwd=tmp_path)
    assert many.returncode == 2 and many.stderr.strip() == ("consensus-mj: error: --set controller.gamma=1,2: run takes "
                                                           "one value per key (consensus-mj sweep runs several)")
    bad = run_cli("compare", "--set", "controller.gamma=-1", cwd=tmp_path)
    assert bad.returncode == 2 and "--set controller.gamma=-1: expected a number > 0, got -1" in bad.stderr
    assert not (tmp_path / "runs" / "paper-case2-dobc-compare").exists()


@pytest.mark.slow
def test_analyze_takes_set_names_the_size_limit_and_prints_json_under_q(tmp_path):
    done = run_cli("-q", "analyze", "paper-case2-network", "--set", "network.delay=20", "--set", "network.loss=0.02",
                   "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    verdict = json.loads(done.stdout)["verdict_text"]
    assert ("its second moment (loss) has 112 rows (agents x (state + delay)), the limit is 48; at this loss the "
            "certificates reach delays up to 4 step(s); loss 0 lifts the limit to 200 step(s)") in verdict
