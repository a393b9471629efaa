"""The commands of ``consensus-mj``: each calls a service and turns its outcome into output and an exit code.

Parsing is :mod:`consensus_mj.cli`; the work is in ``io/`` and ``sim/``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
from pathlib import Path

__all__ = ["COMMANDS", "add_sweep_parser"]

log = logging.getLogger("consensus_mj")


def _say(args, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def _bar(args, total: int, label: str, unit: str = "step"):
    """A tqdm bar on stderr when it is a terminal (and not -q), else None."""
    if args.quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit=unit, unit_scale=True, leave=False, file=sys.stderr, dynamic_ncols=True)


def _render_options(args) -> tuple[tuple[int, int], float]:
    from .core.errors import BadInput
    from .io.video import parse_size

    try:
        size = parse_size(args.render_size)
    except ValueError as error:
        raise BadInput(f"--render-size: {error}") from None
    if not (math.isfinite(args.render_fps) and 0 < args.render_fps <= 240):
        raise BadInput(f"--render-fps: expected a frame rate in (0, 240], got {args.render_fps:g}")
    return size, args.render_fps


# ------------------------------------------------------------- run, compare --


def simulate(args, signals, argv: list[str]) -> int:
    """run and compare: one service call, then the summary and the exit code."""
    from .cli import FLAGS, _error
    from .io.report import summary_text
    from .io.rundir import OutputOptions
    from .io.runs import RunRequest, exit_status, run_to_directory

    comparing = args.command == "compare"
    render = _render_options(args) if args.render else None
    options = OutputOptions(record=not args.no_record, connect=args.connect, render=render)
    request = RunRequest(scenario=args.scenario, compare=comparing, dobc=not getattr(args, "no_dobc", False),
                         plant=args.plant, seed=args.seed, duration=args.duration, allow_unproven=args.allow_unproven,
                         out=args.out, force=args.force, options=options, argv=argv, labels=FLAGS)
    bars: list = []

    def progress(total: int):
        bar = _bar(args, total, Path(str(args.scenario)).stem)
        if bar is None:
            return None
        bars.append(bar)
        offsets = {"": 0, "dobc": 0, "open": total // 2}
        return lambda label, done: bar.update(offsets[label] + done - bar.n)

    try:
        outcome = run_to_directory(request, signals, say=lambda text: _say(args, text), progress=progress)
    finally:
        for bar in bars:
            bar.close()
    for stale in outcome.removed_stale:
        log.warning("removed %s, left by a run that was killed", stale)
    for warning in outcome.written.warnings:
        log.warning("%s", warning)
    if not args.quiet:
        for result in outcome.results.values():
            print(summary_text(result))
        if outcome.combined is not None and outcome.combined.dobc_improvement is not None:
            print(f"DOBC improvement (rms open / rms DOBC): {outcome.combined.dobc_improvement:.1f}x")
    if outcome.written.files:
        _say(args, f"  wrote {outcome.target}/: {', '.join(outcome.written.files)}")
    code, message = exit_status(outcome, signals)
    if message:
        _error(message)
    return code


# ------------------------------------------------------------------ analyze --


def analyze(args, signals, argv: list[str]) -> int:
    from .cli import FLAGS
    from .io.report import analyze_text, certificate_json
    from .sim.pipeline import prepare

    with signals.interruptible():
        prepared = prepare(args.scenario, seed=args.seed, plant=args.plant, dobc=not args.no_dobc, allow_unproven=True,
                           full_proof=True, labels=FLAGS)
    if args.json:
        print(json.dumps(certificate_json(prepared.certificate), indent=2))
    else:
        _say(args, analyze_text(prepared.certificate))
    return 0


def schema(args, signals, argv: list[str]) -> int:
    from .spec.schema import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0


# ------------------------------------------------------------ plot, render --


def plot(args, signals, argv: list[str]) -> int:
    from .io.figures import plot_run_dir  # matplotlib is an optional extra

    return plot_run_dir(args.run_dir, args.out, quiet=args.quiet)


def render(args, signals, argv: list[str]) -> int:
    """consensus-mj render RUN_DIR: video(s) of an existing run; recording.rrd gets them too."""
    from .core.errors import BadInput
    from .io.video import RenderFailed, render_videos

    size, fps = _render_options(args)
    try:
        lines = render_videos(args.run_dir, size=size, fps=fps)
    except RenderFailed as error:
        raise BadInput(str(error)) from None
    for line in lines:
        _say(args, line)
    recording = args.run_dir / "recording.rrd"
    if recording.is_file():
        from .io.recording import add_videos  # rerun

        videos = {}
        for path in sorted(args.run_dir.glob("video*.mp4")):
            label = path.stem[len("video_"):] if path.stem.startswith("video_") else ""
            videos[f"{label}/" if label else ""] = path
        add_videos(recording, videos)
        _say(args, f"  added {', '.join(p.name for p in videos.values())} to {recording}")
    return 0


# -------------------------------------------------------------------- check --


def check(args, signals, argv: list[str]) -> int:
    from .check import check_scenario, format_rows, write_junit
    from .cli import _error
    from .core.errors import Interrupted
    from .io.outputs import check_output_path
    from .io.signals import signal_exit
    from .resources import bundled_scenario_names
    from .spec.scenario import load_scenario

    with signals.interruptible():
        if args.junit is not None:
            check_output_path(args.junit, what="JUnit report")
            if not args.junit.parent.is_dir():
                args.junit.parent.mkdir(parents=True, exist_ok=True)
        names = args.scenarios or bundled_scenario_names()
        scenarios = [load_scenario(name) for name in names]  # every file is validated before any run
    bar = _bar(args, len(scenarios), "check", unit="scenario") if len(scenarios) > 1 else None
    rows = []
    try:
        for scenario in scenarios:
            if bar is not None:
                bar.set_description(str(scenario.name))
            log.info("check: %s", scenario.name)
            rows.extend(check_scenario(scenario, should_stop=signals.pending, interruptible=signals.interruptible))
            if signals.pending():
                break
            if bar is not None:
                bar.update(1)
    except Interrupted:
        pass  # signals.pending() names it
    finally:
        if bar is not None:
            bar.close()
    if signals.pending():
        _error(f"check interrupted by {signals.pending()} after {len({r.scenario for r in rows})} of {len(scenarios)} scenarios")
        return signal_exit(signals.pending())
    failed = [row for row in rows if row.passed is False]
    if not args.quiet:
        print(format_rows(rows))
    else:
        for row in failed:
            _error(f"{row.scenario}: {row.key}: FAIL ({row.value} against {row.bound}, run {row.status})")
    if args.junit is not None:
        write_junit(args.junit, rows)
        _say(args, f"wrote {args.junit}")
    return 1 if failed else 0


# -------------------------------------------------------------------- sweep --


def add_sweep_parser(sub, common) -> None:
    sw = sub.add_parser("sweep", parents=[common], help="Monte-Carlo sweep: a scenario over seeds and swept keys")
    sw.add_argument("scenario", help="path or bundled name")
    sw.add_argument("--seeds", default=None, help="seeds: 1-256, 1,5,9 or 3 (default: the scenario's seed)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="sweep a key path of the file format over values (repeatable: the sweep is the product)")
    sw.add_argument("--plant", help="override every point's plant.kind")
    sw.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: CPU count; 1 runs in this process)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run the batches on a Dask distributed cluster (tcp://HOST:PORT)")
    sw.add_argument("--out", type=Path, help="output directory (default runs/<scenario name>-sweep/)")
    sw.add_argument("--resume", action="store_true", help="keep the rows of DIR/runs.csv and run only the missing points")
    sw.add_argument("--force", action="store_true", help="replace an existing sweep directory")
    sw.add_argument("--record-worst", action="store_true", help="re-run the point with the largest rms into DIR/worst/ (recording included)")
    sw.add_argument("--compare", action="store_true", help="also run every point without the observer: dobc_improvement column")
    sw.add_argument("--allow-unproven", action="store_true", help="run points whose law the gate refuses")


def _sweep_line(outcome) -> str:
    """What the sweep did, truthfully: runs made and kept, failures, and the rms over the runs that ended ok."""
    rms = outcome.summary["overall"]["metrics"]["rms_after_transient"]
    made = f"{outcome.ran} run(s) in {outcome.wall_time_s:.1f} s" + (f", {outcome.resumed} kept from before"
                                                                     if outcome.resumed else "")
    if not rms.get("count"):
        return f"  {made}; {outcome.failed} of {len(outcome.rows)} not ok; no run ended ok, so no rms statistics"
    return (f"  {made}; {outcome.failed} of {len(outcome.rows)} not ok; rms after transient over the {rms['count']} ok "
            f"run(s): p50 {rms['p50']:.4g}, p95 {rms['p95']:.4g}, max {rms['max']:.4g} m")


def sweep(args, signals, argv: list[str]) -> int:
    """consensus-mj sweep: the sweep directory service, then --record-worst through the run service."""
    if not args.scheduler and isinstance(args.workers, int) and args.workers > 1:
        from .sim.workers import start_worker_server  # standard library only

        start_worker_server()  # the workers' imports run beside this command's own
    from .cli import _error
    from .io.signals import signal_exit
    from .io.sweepdir import run_sweep
    from .spec.points import plan_points
    from .spec.scenario import load_scenario

    with signals.interruptible():
        scenario = load_scenario(args.scenario)
        plan = plan_points(args.seeds if args.seeds is not None else str(scenario.seed), args.set, plant=args.plant)
    bar = _bar(args, len(plan), str(scenario.name), unit="run")

    def progress(done: int, planned: int) -> None:
        if bar is not None:
            bar.update(done - bar.n)

    try:
        outcome = run_sweep(scenario, plan, out=args.out, workers=args.workers, scheduler=args.scheduler,
                            resume=args.resume, force=args.force, compare=args.compare,
                            allow_unproven=args.allow_unproven, argv=argv, should_stop=signals.pending,
                            interruptible=signals.interruptible, on_progress=progress, log=lambda t: _say(args, t))
    finally:
        if bar is not None:
            bar.close()
    if outcome.interrupted_by:
        _error(f"sweep interrupted by {outcome.interrupted_by}: {len(outcome.rows)} of {outcome.planned} rows written to "
               f"{outcome.directory / 'runs.csv'} (finish with --resume)")
        return signal_exit(outcome.interrupted_by)
    _say(args, _sweep_line(outcome))
    return _record_worst(args, signals, argv, scenario, plan, outcome) if args.record_worst else 0


def _record_worst(args, signals, argv: list[str], scenario, plan, outcome) -> int:
    """The point with the largest rms, run again into DIR/worst/ through the run service (recording included)."""
    from .cli import _error
    from .io.rundir import OutputOptions
    from .io.runs import RunRequest, exit_status, run_to_directory
    from .io.sweepdir import worst_point

    worst = worst_point(scenario, plan, outcome.rows)
    if worst is None:
        _error("--record-worst: no run has an rms_after_transient")
        return 1
    target = outcome.directory / "worst"
    _say(args, f"  worst run: point {worst.point.index} (seed {worst.point.seed}, rms "
               f"{worst.row.metric('rms_after_transient'):.4g} m) -> {target}/")
    request = RunRequest(scenario=worst.scenario, allow_unproven=args.allow_unproven, out=target, force=True,
                         options=OutputOptions(), argv=argv)
    recorded = run_to_directory(request, signals)
    code, message = exit_status(recorded, signals)
    if message:
        _error(message)
    return code


COMMANDS = {
    "run": simulate,
    "compare": simulate,
    "analyze": analyze,
    "schema": schema,
    "plot": plot,
    "render": render,
    "check": check,
    "sweep": sweep,
}
