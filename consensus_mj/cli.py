"""The ``consensus-mj`` command: ``run``, ``compare``, ``analyze`` and ``plot``.

Exit status: 0 done, 1 an exception stopped the run (outputs so far are
written), 2 bad input (one line on stderr, nothing written), 3 the run
diverged, 130 / 143 interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
from pathlib import Path

import numpy as np

from .api import apply_overrides, make_plant
from .io.outputs import OutputError, prepare_run_dir, write_json, write_npz, write_text
from .sim.loop import Interrupted, RunResult, run_loop
from .sim.proof import gate, prove
from .spec.scenario import PLANT_KINDS, ScenarioError, load_scenario

__all__ = ["main"]

DEFAULT_SCENARIO = "paper-case2-dobc"
DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="consensus-mj", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="simulate a scenario and write its outputs")
    _simulation_flags(run, default_out="runs/<scenario name>/")
    run.add_argument("--no-dobc", action="store_true", help="run law (7) without the disturbance observer")

    cmp_ = sub.add_parser("compare", help="run a scenario with DOBC on and off into one recording")
    _simulation_flags(cmp_, default_out="runs/<scenario name>-compare/")

    chk = sub.add_parser("check", help="run scenarios against their [regression] bounds")
    chk.add_argument("scenarios", nargs="*", help="paths or bundled names (default: every bundled scenario)")
    chk.add_argument("--junit", type=Path, metavar="FILE", help="also write a JUnit XML report")

    plot = sub.add_parser("plot", help="write PNG figures in the style of the paper's Figures 2-5")
    plot.add_argument("run_dir", type=Path, help="a run directory (trajectory.npz, metrics.json)")
    plot.add_argument("--out", type=Path, help="where to write the PNGs (default RUN_DIR/figures/)")

    ana = sub.add_parser("analyze", help="print the paper's stability conditions for a scenario")
    ana.add_argument("scenario", help="path or bundled name")
    ana.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ana.add_argument("--seed", type=int, help="override the scenario's seed (generated graphs)")
    return parser


def _simulation_flags(parser: argparse.ArgumentParser, *, default_out: str) -> None:
    """Flags shared by ``run`` and ``compare``."""
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help=f"path or bundled name (default {DEFAULT_SCENARIO})")
    parser.add_argument("--plant", choices=PLANT_KINDS, help="override the scenario's plant.kind")
    parser.add_argument("--out", type=Path, help=f"output directory (default {default_out})")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, help="override the duration [s] (the evaluation window keeps its fraction)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    parser.add_argument("--allow-unproven", action="store_true", help="run gains outside the proven region")
    _recording_flags(parser)


def _recording_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    parser.add_argument(
        "--connect", nargs="?", const=DEFAULT_VIEWER, metavar="URL",
        help=f"also stream the recording to a running rerun viewer (default {DEFAULT_VIEWER})",
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "analyze":
            return _analyze(args)
        if args.command == "plot":
            from .io.figures import plot_run_dir  # matplotlib is an optional extra

            return plot_run_dir(args.run_dir, args.out)
        if args.command == "compare":
            return _compare(args)
        if args.command == "check":
            return _check(args)
        return _run(args)
    except (ScenarioError, OutputError) as error:
        print(f"consensus-mj: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # stdout closed early (e.g. piped into head): not an error of ours.
        sys.stderr.close()
        return 0


# ------------------------------------------------------------------ analyze --


def _fmt_complex(z: list[float]) -> str:
    re, im = z
    return f"{re:.4g}" if abs(im) < 1e-9 else f"{re:.4g}{'+' if im > 0 else '-'}{abs(im):.4g}j"


def _fmt_bound(value: float) -> str:
    return "none (all real)" if math.isinf(value) else f"{value:.3f}"


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _analyze(args) -> int:
    scenario = apply_overrides(load_scenario(args.scenario), seed=args.seed)
    setup = scenario.realize()
    report = prove(setup).report
    if args.json:
        print(json.dumps(_json_safe(report), indent=2))
        return 0
    print(f"scenario {report['scenario']}: {report['agents']} agents, axes {', '.join(report['axes'])}, gamma = {report['gamma']:g}")
    print(f"{'mode':<6} {'reach':<6} {'bound (10) exact':>16} {'paper form':>11} {'Theta abscissa':>15}  eig(L + B)")
    for mode in report["modes"]:
        eig = mode["eigenvalues_Lbar"]
        shown = ", ".join(_fmt_complex(z) for z in eig[:6]) + (f", ... ({len(eig)} in all)" if len(eig) > 6 else "")
        print(
            f"{mode['name']:<6} {'yes' if mode['leader_reaches_all'] else 'NO':<6} "
            f"{_fmt_bound(mode['theorem4_bound_exact']):>16} {_fmt_bound(mode['theorem4_bound_paper_form']):>11} "
            f"{mode['theta_spectral_abscissa']:>15.4f}  {shown}{'' if mode['used'] else '  (not used)'}"
        )
    print(
        f"Theorem 4: gamma < {_fmt_bound(report['theorem4_bound_exact'])} (exact (10)); "
        f"the paper's quoted form gives {_fmt_bound(report['theorem4_bound_paper_form'])}"
    )
    obs = report["observer"]
    if obs is None:
        print("observer: off (law (7), dhat = 0)")
    else:
        poles = ", ".join(_fmt_complex(p) for p in obs["poles"])
        sym = ", ".join(f"{v:.4g}" for v in obs["lemma7_symmetric_part_eigenvalues"])
        placed = " (placed at the requested poles)" if report["observer_poles_requested"] else ""
        print(
            f"observer: (W, C) observable: {'yes' if obs['observable'] else 'NO'}; "
            f"K = [{', '.join(f'{k:.6g}' for k in obs['K'])}]{placed}; "
            f"eig(W + K C) = {poles}: {'Hurwitz' if obs['hurwitz'] else 'NOT Hurwitz'}"
        )
        print(
            f"Lemma 7 read literally (25): symmetric part of W + K C has eigenvalues {sym}: "
            f"{'negative definite' if obs['lemma7_negative_definite'] else 'not negative definite'}"
            " (Hurwitz is what (24) needs; NOTES.md item 3)"
        )
    print(f"verdict: {report['verdict']}")
    return 0


# ---------------------------------------------------------------------- run --


def _on_signal(signum, _frame):
    raise Interrupted(signal.Signals(signum).name)


@contextlib.contextmanager
def _signals_interrupt():
    """SIGINT / SIGTERM raise Interrupted: the loop stops and keeps its data."""
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT / SIGTERM are held while outputs are written; the list tells which came."""
    pending: list[str] = []
    previous = {
        sig: signal.signal(sig, lambda signum, _f: pending.append(signal.Signals(signum).name))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield pending
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _prepare(args, *, dobc: bool = True):
    """Load, override and realize the scenario of ``run``/``compare`` (no output yet)."""
    scenario = apply_overrides(load_scenario(args.scenario), seed=args.seed, duration=args.duration, dobc=dobc)
    setup = scenario.realize()
    gate(prove(setup), allow_unproven=args.allow_unproven)
    return scenario, setup, args.plant or scenario.plant.kind


def _unproven_note(report: dict) -> tuple[str, ...]:
    """An event for runs whose gains the checks would refuse (--allow-unproven)."""
    return () if report["proven"] else (f"refused without --allow-unproven: {report['verdict']}",)


def _announce(scenario, kind: str, out: Path) -> None:
    print(
        f"{scenario.name}: simulating {scenario.duration:g} s of {scenario.n_agents} agents on the {kind} plant -> {out}/",
        flush=True,
    )


def _exit_status(results: list[RunResult], pending: list[str]) -> int:
    for result in results:
        if result.status == "interrupted":
            return EXIT_SIGNAL.get(result.interrupted_by, 130)
    if pending:
        return EXIT_SIGNAL.get(pending[0], 130)
    for result in results:
        if result.status == "error":
            print(f"consensus-mj: {result.events[-1][1]} (outputs so far were written)", file=sys.stderr)
            return EXIT_ERROR
    if any(result.status == "diverged" for result in results):
        return EXIT_DIVERGED
    return 0


def _record(args, out: Path, runs: list) -> list[str]:
    if args.no_record and args.connect is None:
        return []
    from .io.recording import write_recording  # the only module that imports rerun

    path = None if args.no_record else out / "recording.rrd"
    for warning in write_recording(path, runs, connect=args.connect):
        print(f"consensus-mj: warning: {warning}", file=sys.stderr)
    return [] if path is None else ["recording.rrd"]


def _run(args) -> int:
    scenario, setup, kind = _prepare(args, dobc=not args.no_dobc)
    plant = make_plant(setup, kind)
    report = prove(setup).report
    out = prepare_run_dir(args.out or Path("runs") / scenario.name, force=args.force)
    written = []
    model_xml = getattr(plant, "model_xml", None)
    if model_xml is not None:
        # The compiled team as built, so a run can be inspected and reproduced.
        write_text(out / "model.xml", model_xml)
        written.append("model.xml")

    _announce(scenario, kind, out)
    with _signals_interrupt():
        result = run_loop(setup, plant, dobc=scenario.observer, notes=_unproven_note(report))
    with _signals_deferred() as pending:
        metrics = run_metrics(setup, result)
        write_npz(out / "trajectory.npz", result.arrays())
        write_json(out / "metrics.json", metrics)
        written = ["metrics.json", "trajectory.npz"] + written
        label = "DOBC" if result.dobc else "law (7), no observer"
        written += _record(args, out, [("", label, setup, result, report, metrics)])
    _print_summary(metrics, result, out, written)
    return _exit_status([result], pending)


def _compare(args) -> int:
    scenario, setup, kind = _prepare(args)
    if not scenario.observer:
        raise ScenarioError(f"{scenario.source}: observer.enabled: compare needs the observer on (it runs with and without it)")
    report = prove(setup).report
    out = prepare_run_dir(args.out or Path("runs") / f"{scenario.name}-compare", force=args.force)
    results = {}
    _announce(scenario, kind, out)
    with _signals_interrupt():
        for label, dobc in (("dobc", True), ("open", False)):
            # Same setup: identical initial conditions, graphs and disturbances.
            results[label] = run_loop(setup, make_plant(setup, kind), dobc=dobc, notes=_unproven_note(report))
            if results[label].status == "interrupted":
                break
    with _signals_deferred() as pending:
        metrics = {label: run_metrics(setup, result) for label, result in results.items()}
        combined = {"scenario": scenario.name, "plant": kind, "seed": scenario.seed, "runs": metrics}
        if len(metrics) == 2:
            dobc_rms = metrics["dobc"]["tracking"]["rms_after_transient"]
            open_rms = metrics["open"]["tracking"]["rms_after_transient"]
            combined["dobc_improvement"] = (open_rms / dobc_rms) if dobc_rms and open_rms is not None else None
        written = ["metrics.json"]
        for label, result in results.items():
            write_npz(out / f"trajectory_{label}.npz", result.arrays())
            written.append(f"trajectory_{label}.npz")
        write_json(out / "metrics.json", combined)
        names = {"dobc": "DOBC (26) + observer (21)", "open": "law (7), no observer"}
        runs = [(f"{label}/", names[label], setup, result, report, metrics[label]) for label, result in results.items()]
        written += _record(args, out, runs)
    for label, result in results.items():
        _print_summary(metrics[label], result, out, [])
    improvement = combined.get("dobc_improvement")
    if improvement is not None:
        print(f"DOBC improvement (rms open / rms DOBC): {improvement:.1f}x")
    print(f"  wrote {out}/: {', '.join(written)}")
    return _exit_status(list(results.values()), pending)


def _check(args) -> int:
    from .check import Progress, check_scenario, format_rows, write_junit
    from .resources import scenarios_dir

    names = args.scenarios or sorted(p.stem for p in scenarios_dir().glob("*.toml"))
    scenarios = [load_scenario(name) for name in names]  # every file is validated before any run
    progress = Progress(len(scenarios))
    rows = []
    with _signals_interrupt():
        try:
            for done, scenario in enumerate(scenarios):
                progress.show(done, scenario.name)
                rows.extend(check_scenario(scenario))
                if "interrupted" in rows[-1].status:
                    raise Interrupted("SIGINT" if "SIGINT" in rows[-1].status else "SIGTERM")
        except Interrupted as stop:
            progress.close()
            print(f"consensus-mj: check interrupted by {stop.signal_name}", file=sys.stderr)
            return EXIT_SIGNAL.get(stop.signal_name, 130)
    progress.close()
    print(format_rows(rows))
    if args.junit is not None:
        write_junit(args.junit, rows)
        print(f"wrote {args.junit}")
    return 0 if all(row.passed for row in rows) else EXIT_ERROR


def run_metrics(setup, result: RunResult) -> dict:
    """``metrics.json`` content for a run."""
    s = setup.scenario
    real_time = result.t[-1] / result.wall_time_s if len(result.t) and result.wall_time_s > 0 else None
    return _json_safe(
        {
            "scenario": s.name,
            "source": s.source,
            "plant": result.plant,
            "dobc": result.dobc,
            "seed": s.seed,
            "duration": s.duration,
            "simulated_time": float(result.t[-1]) if len(result.t) else 0.0,
            "status": result.status,
            "transient_s": s.transient,
            "agents": s.n_agents,
            "axes": list(s.axes),
            "gamma": s.gamma,
            "K": [float(k) for k in s.K],
            "control_period": s.control_period,
            "physics_timestep": s.plant.timestep if result.plant == "mujoco" else None,
            **result.metrics,
            "wall_time_s": result.wall_time_s,
            "real_time_factor": real_time,
            "physics_steps": result.physics_steps,
            "control_steps": result.control_steps,
            "events": [{"t": float(t), "text": text} for t, text in result.events],
        }
    )


def _print_summary(metrics: dict, result: RunResult, out: Path, written: list[str]) -> None:
    tr, dist = metrics["tracking"], metrics["disturbance"]
    axes = metrics["axes"]

    def num(value, fmt=".4f") -> str:
        if value is None:
            return "-"
        if fmt == ".4f" and 0 < abs(value) < 1e-3:
            return format(value, ".2e")
        return format(value, fmt)

    print(
        f"{metrics['scenario']}: plant {metrics['plant']}, DOBC {'on' if metrics['dobc'] else 'off'}, "
        f"seed {metrics['seed']}, {metrics['agents']} agents, status {metrics['status']}"
    )
    header = f"  {'':<34}{'all':>9}" + "".join(f"{a:>9}" for a in axes)
    print(header)
    w = metrics["transient_s"]
    rows = [
        (f"rms |x - x0| after {w:g} s [m]", tr["rms_after_transient"], [tr["per_axis"][a]["rms_after_transient"] for a in axes]),
        ("max |x - x0| at the end [m]", tr["max_abs_final"], [tr["per_axis"][a]["max_abs_final"] for a in axes]),
        (f"rms |d - dhat| after {w:g} s [m/s]", dist["rms_estimation_error_after_transient"], [dist["per_axis_rms_estimation_error"][a] for a in axes]),
    ]
    for label, total, per_axis in rows:
        print(f"  {label:<34}{num(total):>9}" + "".join(f"{num(v):>9}" for v in per_axis))
    print(f"  {'settling time (' + format(tr['settling_tolerance'], 'g') + ' m) [s]':<34}{num(tr['settling_time'], '.2f'):>9}")
    rtf = metrics["real_time_factor"]
    print(
        f"  {metrics['control_steps']} control steps, {metrics['physics_steps']} physics steps, "
        f"wall {metrics['wall_time_s']:.2f} s ({num(rtf, '.0f')}x real time)"
    )
    if written:
        print(f"  wrote {out}/: {', '.join(written)}")
    for t, text in result.events:
        if text.startswith(("diverged", "interrupted", "error")):
            print(f"  {text} at t = {t:.2f} s")
