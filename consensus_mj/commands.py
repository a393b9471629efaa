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


# Standard output that failed (a full or closed device): the work goes on, the command ends with exit 1.
_STDOUT: dict[str, OSError] = {}


def _say(args, text: str) -> None:
    """Print unless -q; a failing stdout is remembered, never the end of the work (its outputs still get written)."""
    if args.quiet or _STDOUT:
        return
    try:
        print(text, flush=True)
    except OSError as error:
        # A closed pipe (piped into head) is the reader's choice, not a failure; a full device is.
        _STDOUT["closed" if isinstance(error, BrokenPipeError) else "error"] = error
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the interpreter's own final flush must not fail again


def _output(args, text: str) -> None:
    """Print a command's product (analyze's report, the schema): -q silences chatter, not the output asked for."""
    quiet = args.quiet
    args.quiet = False
    try:
        _say(args, text)
    finally:
        args.quiet = quiet


def _failed_stdout() -> int:
    """Exit 1 with one line when stdout failed (a command whose work is its output), else 0."""
    from .cli import _error

    message = _stdout_failure()
    if message is None:
        return 0
    _error(message.replace("; the outputs were written", ""))
    return 1


def _stdout_failure() -> str | None:
    """The one line for a failed stdout, if it failed."""
    error = _STDOUT.get("error")
    return None if error is None else f"stdout: cannot write ({error.strerror or error}); the outputs were written"


def _bar(args, total: int, label: str, unit: str = "step", *, delay: float = 0.0):
    """A tqdm bar on stderr when it is a terminal (and not -q), else None; drawn once ``delay`` seconds have passed."""
    if args.quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit=unit, unit_scale=True, leave=False, file=sys.stderr, dynamic_ncols=True,
               delay=delay)
    _tick(bar)
    return bar


def _tick(bar) -> None:
    """Redraw ``bar`` every second until it is closed: its elapsed time moves while a batch (many runs stepped
    together, counted when the batch ends) is running, so a long first batch is not a frozen line."""
    import threading
    import time

    def redraw() -> None:
        while not bar.disable:
            time.sleep(1.0)
            if not bar.disable:
                bar.refresh()

    threading.Thread(target=redraw, name="progress-tick", daemon=True).start()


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


# The modules every simulating command imports, outside the window in which a signal raises (see import_quietly).
PIPELINE = ("numpy", "scipy.linalg", "pydantic", "consensus_mj.sim.pipeline")


def simulate(args, signals, argv: list[str]) -> int:
    """run and compare: one service call, then the summary and the exit code."""
    signals.import_quietly(*PIPELINE)
    from .cli import FLAGS, _error
    from .io.report import summary_text
    from .io.rundir import OutputOptions
    from .io.runs import RunRequest, exit_status, run_to_directory

    comparing = args.command == "compare"
    render = _render_options(args) if args.render else None
    options = OutputOptions(record=not args.no_record, connect=args.connect, render=render)
    request = RunRequest(scenario=args.scenario, compare=comparing, dobc=not getattr(args, "no_dobc", False),
                         plant=args.plant, seed=args.seed, duration=args.duration, allow_unproven=args.allow_unproven,
                         out=args.out, force=args.force, options=options, argv=argv, labels=FLAGS, sets=tuple(args.set))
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
    for result in outcome.results.values():
        _say(args, summary_text(result))
    if outcome.combined is not None and outcome.combined.dobc_improvement is not None:
        _say(args, f"DOBC improvement (rms open / rms DOBC): {outcome.combined.dobc_improvement:.1f}x")
    if outcome.written.files:
        _say(args, f"  wrote {outcome.target}/: {', '.join(outcome.written.files)}")
    if args.render and any(name.endswith(".mp4") for name in outcome.written.files):
        _video_note()
    code, message = exit_status(outcome, signals)
    if message is None and code == 0 and _stdout_failure():
        code, message = 1, _stdout_failure()
    if message:
        _error(message)
    return code


# ------------------------------------------------------------------ analyze --


def analyze(args, signals, argv: list[str]) -> int:
    signals.import_quietly(*PIPELINE)
    from .cli import FLAGS
    from .io.report import analyze_text, certificate_json
    from .sim.pipeline import prepare
    from .spec.points import set_values
    from .spec.scenario import load_scenario

    import threading

    what = "bounds, switching, transient" + (", delay and loss scans" if args.network else "")
    note = threading.Timer(1.0, lambda: print(f"consensus-mj: certifying {args.scenario} ({what})...",
                                              file=sys.stderr, flush=True))
    note.daemon = True
    if not args.quiet:
        note.start()  # a line on stderr when the certificate takes more than a second
    try:
        with signals.interruptible():
            scenario, _ = set_values(load_scenario(args.scenario), args.set, command="analyze")
            prepared = prepare(scenario, seed=args.seed, plant=args.plant, dobc=not args.no_dobc,
                               allow_unproven=True, full_proof=True, network_scan=args.network, labels=FLAGS)
    finally:
        note.cancel()
    _output(args, json.dumps(certificate_json(prepared.certificate), indent=2) if args.json else analyze_text(prepared.certificate))
    return _failed_stdout()


def schema(args, signals, argv: list[str]) -> int:
    from .spec.schema import scenario_json_schema

    _output(args, json.dumps(scenario_json_schema(), indent=2))
    return _failed_stdout()


# ------------------------------------------------------------ plot, render --


def plot(args, signals, argv: list[str]) -> int:
    from .io.figures import plot_run_dir  # matplotlib is an optional extra

    return plot_run_dir(args.run_dir, args.out, quiet=args.quiet)


def render(args, signals, argv: list[str]) -> int:
    """consensus-mj render RUN_DIR: video(s) of an existing run; recording.rrd gets them too."""
    from .core.errors import BadInput
    from .io.video import RenderFailed, render_videos

    size, fps = _render_options(args)
    recording = args.run_dir / "recording.rrd"
    _say(args, f"{args.run_dir}: rendering the MuJoCo camera at {size[0]}x{size[1]}, {fps:g} fps (offscreen GL: a "
               "minute or more for a long run)...")
    if recording.is_file():
        from .io.recording import read_recording  # rerun
        from .io.runread import load_run_dir

        load_run_dir(args.run_dir)  # what the video is added with, checked before anything is rendered
        read_recording(recording)
    before = {path: path.stat().st_mtime_ns for path in args.run_dir.glob("video*.mp4")}
    try:
        lines = render_videos(args.run_dir, size=size, fps=fps)
    except RenderFailed as error:
        raise BadInput(str(error)) from None
    for line in lines:
        _say(args, line)
    if recording.is_file():
        _add_rendered(args, recording, before)
        _video_note()
    return _failed_stdout()


def _video_note() -> None:
    """Warn (once: one command, one line) when the viewer here cannot play the video just embedded."""
    from .io.video import viewer_video_note

    note = viewer_video_note()
    if note is not None:
        log.warning("%s", note)


def _add_rendered(args, recording, before: dict) -> None:
    """Add the new videos to the recording; if that fails, remove the videos this command rendered."""
    from .io.recording import add_videos

    videos = {}
    for path in sorted(args.run_dir.glob("video*.mp4")):
        label = path.stem[len("video_"):] if path.stem.startswith("video_") else ""
        videos[f"{label}/" if label else ""] = path
    try:
        add_videos(recording, videos)
    except BaseException:
        for path in videos.values():
            if before.get(path) != path.stat().st_mtime_ns:
                path.unlink(missing_ok=True)
        raise
    _say(args, f"  added {', '.join(p.name for p in videos.values())} to {recording}")


# -------------------------------------------------------------------- check --


def check(args, signals, argv: list[str]) -> int:
    signals.import_quietly(*PIPELINE, "mujoco", "consensus_mj.plants.mujoco")
    from .check import check_scenario, format_rows, write_junit
    from .cli import _error
    from .core.errors import Interrupted
    from .io.outputs import check_output_path, make_directories
    from .io.signals import signal_exit
    from .resources import bundled_scenario_names
    from .spec.scenario import load_scenario

    with signals.interruptible():
        if args.junit is not None:
            check_output_path(args.junit, what="JUnit report")
            if not args.junit.parent.is_dir():
                make_directories(args.junit.parent)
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
        _say(args, format_rows(rows))
    else:
        for row in failed:
            _error(f"{row.scenario}: {row.key}: FAIL ({row.value} against {row.bound}, run {row.status})")
    if args.junit is not None:
        write_junit(args.junit, rows)
        _say(args, f"wrote {args.junit}")
    return 1 if failed else 0


# -------------------------------------------------------------------- sweep --


def _add_executor_arguments(parser) -> None:
    """Where the batches run: ``--workers`` (local processes) or ``--scheduler`` (Dask): sweep and scorecard alike."""
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="local worker processes (default: CPU count; 1 runs in this process)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the batches on a Dask distributed cluster (tcp://HOST:PORT)")


def add_sweep_parser(sub, common) -> None:
    sw = sub.add_parser("sweep", parents=[common], help="Monte-Carlo sweep: a scenario over seeds and swept keys")
    sw.add_argument("scenario", help="path or bundled name")
    sw.add_argument("--seeds", default=None, help="seeds: 1-256, 1,5,9 or 3 (default: the scenario's seed)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="sweep a key path of the file format over values (repeatable: the sweep is the product)")
    sw.add_argument("--plant", help="override every point's plant.kind")
    _add_executor_arguments(sw)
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
    outside = outcome.summary.get("rows_outside_plan", 0)
    if outside:
        made += f" ({outside} row(s) of points not in this plan stay in runs.csv)"
    from .io.sweepout import window_line

    unproven = outcome.summary["overall"].get("unproven", 0)
    if unproven:
        made += f"; {unproven} unproven (--allow-unproven), not in the statistics"
    if not rms.get("count"):
        return f"  {made}; {outcome.failed} of {len(outcome.rows)} not ok; no proven run ended ok, so no rms statistics"
    return (f"  {made}; {outcome.failed} of {len(outcome.rows)} not ok; rms after the window's start over the "
            f"{rms['count']} ok run(s): p50 {rms['p50']:.4g}, p95 {rms['p95']:.4g}, max {rms['max']:.4g} m\n"
            + window_line(outcome.summary["window"], runs=rms["count"]))


def sweep(args, signals, argv: list[str]) -> int:
    """consensus-mj sweep: the sweep directory service, then --record-worst through the run service."""
    if not args.scheduler and isinstance(args.workers, int) and args.workers > 1:
        from .sim.workers import start_worker_server  # standard library only

        start_worker_server()  # the workers' imports run beside this command's own
    signals.import_quietly(*PIPELINE)
    from .cli import _error
    from .io.signals import signal_exit
    from .io.sweepdir import run_sweep
    from .spec.points import plan_points
    from .spec.scenario import load_scenario

    with signals.interruptible():
        scenario = load_scenario(args.scenario)
        plan = plan_points(args.seeds if args.seeds is not None else str(scenario.seed), args.set, plant=args.plant)
    checking = _bar(args, len(plan), f"{scenario.name}: checking", unit="point", delay=1.0)  # long plans only
    bar = None

    def checked(done: int, planned: int) -> None:
        if checking is not None:
            checking.update(done - checking.n)

    def progress(done: int, planned: int) -> None:
        nonlocal bar
        if checking is not None:
            checking.close()
        if bar is None:
            bar = _bar(args, len(plan), str(scenario.name), unit="run")
        if bar is not None:
            bar.update(done - bar.n)

    try:
        outcome = run_sweep(scenario, plan, out=args.out, workers=args.workers, scheduler=args.scheduler,
                            resume=args.resume, force=args.force, compare=args.compare,
                            allow_unproven=args.allow_unproven, argv=argv, should_stop=signals.pending,
                            interruptible=signals.interruptible, on_progress=progress, on_check=checked,
                            log=lambda t: _say(args, t))
    finally:
        for shown in (checking, bar):
            if shown is not None:
                shown.close()
    if outcome.interrupted_by:
        _error(f"sweep interrupted by {outcome.interrupted_by}: {len(outcome.rows)} of {outcome.planned} rows written to "
               f"{outcome.directory / 'runs.csv'} (finish with --resume)")
        return signal_exit(outcome.interrupted_by)
    if outcome.worker_lost:
        _error(f"sweep stopped: {outcome.worker_lost}: {len(outcome.rows)} of {outcome.planned} rows written to "
               f"{outcome.directory / 'runs.csv'} (finish with --resume)")
        return 1
    _say(args, _sweep_line(outcome))
    return _record_worst(args, signals, argv, scenario, plan, outcome) if args.record_worst else 0


def _record_worst(args, signals, argv: list[str], scenario, plan, outcome) -> int:
    """The point with the largest rms, run again into DIR/worst/ through the run service (recording included)."""
    from .cli import _error
    from .io.rundir import OutputOptions
    from .io.runs import RunRequest, exit_status, run_to_directory
    from .io.sweepdir import worst_point, worst_rank

    worst = worst_point(scenario, plan, outcome.rows)
    if worst is None:
        _error("--record-worst: no run has an rms_after_transient")
        return 1
    target = outcome.directory / "worst"
    _say(args, f"  worst run: point {worst.point.index} (seed {worst.point.seed}, rms "
               f"{worst.row.metric('rms_after_transient'):.4g} m) -> {target}/")
    rank = worst_rank(worst, outcome.rows)
    request = RunRequest(scenario=worst.scenario, allow_unproven=args.allow_unproven, out=target, force=True,
                         options=OutputOptions(sweep_rank=rank), argv=argv)
    recorded = run_to_directory(request, signals)
    code, message = exit_status(recorded, signals)
    if message:
        _error(message)
    return code


# ----------------------------------------------------------- list, show, init --


def _clip(text: str, width: int) -> str:
    """``text`` cut at a word boundary to at most ``width`` characters, with an ellipsis when cut."""
    if len(text) <= width:
        return text
    return text[: width - 3].rsplit(" ", 1)[0].rstrip(",;:") + "..."


def list_scenarios(args, signals, argv: list[str]) -> int:
    """The bundled scenarios, one line each: name, team, plant, what it is, and the rms its regression bound allows."""
    from .io.report import table
    from .resources import bundled_scenario_names
    from .spec.scenario import load_scenario

    rows = []
    for name in bundled_scenario_names():
        s = load_scenario(name)
        bound = s.regression.max_rms_after_transient
        rows.append([name, f"{s.agents} x {s.plant.robot}", s.plant.kind.value, f"{s.duration:g} s",
                     "-" if bound is None else f"<= {bound:g} m", _clip(s.description.split(". ")[0], 70)])
    _say(args, table(["scenario", "team", "plant", "run", "rms bound", "what"], rows, align="<<<><<"))
    _say(args, "consensus-mj show NAME prints one; consensus-mj init NAME [DIR] copies it to start your own.")
    return 0


def show(args, signals, argv: list[str]) -> int:
    """The TOML text of a bundled scenario (or of a file), exactly."""
    from .spec.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    _say(args, scenario.source_bytes.decode("utf-8").rstrip("\n"))
    return _failed_stdout()


def init(args, signals, argv: list[str]) -> int:
    """Copy a bundled scenario (and the MJCF of its robot) into DIR as a starting point that runs as is."""
    from .core.errors import BadInput
    from .io.outputs import check_output_path, make_directories, write_bytes
    from .plants import ROBOT_FILE_NAMES
    from .resources import bundled_scenario, models_dir
    from .spec.scenario import load_scenario

    source = bundled_scenario(args.name)
    if source is None:
        raise BadInput(f"init {args.name}: no bundled scenario of that name (consensus-mj list)")
    scenario = load_scenario(source)
    directory = args.dir
    target = directory / f"{args.name}.toml"
    robot_name = ROBOT_FILE_NAMES.get(scenario.plant.robot)
    robot = directory / robot_name if robot_name else None
    for path in [target] + ([robot] if robot is not None else []):
        check_output_path(path)
    if target.exists() and not args.force:
        raise BadInput(f"{target}: exists (pass --force to overwrite it)")
    bundled = (models_dir() / robot_name).read_bytes() if robot_name else b""
    # The robot's file is the user's once it is there: an identical copy is no obstacle, an edited one is kept
    # (even with --force, which is about the scenario file).
    keep_robot = robot is not None and robot.is_file()
    make_directories(directory)
    if robot_name is None:
        hint = ""
    elif scenario.plant.robot == "diff_drive":
        hint = (f"# The robot is the bundled 'diff_drive' ({robot_name} is copied here to read; the differential-drive"
                " plant runs only under its bundled name).\n")
    else:
        hint = (f"# The robot is the bundled {scenario.plant.robot!r}; to change it, edit {robot_name} (copied here)"
                f" and set plant.robot = \"{robot_name}\".\n")
    note = f"# Copied by consensus-mj init from the bundled {args.name}. It runs as is: consensus-mj run {target.name}\n" + hint
    write_bytes(target, note.encode("utf-8") + scenario.source_bytes)
    written = [target]
    kept = ""
    if robot is not None and robot_name is not None:
        if not keep_robot:
            write_bytes(robot, bundled)
            written.append(robot)
        elif robot.read_bytes() != bundled:
            kept = f" (kept your edited {robot}: delete it to get the bundled copy)"
    _say(args, f"wrote {', '.join(str(p) for p in written)}{kept}; run it with: consensus-mj run {target}")
    return _failed_stdout()


# ---------------------------------------------------------------- scorecard --


def add_scorecard_parser(sub, common) -> None:
    sc = sub.add_parser("scorecard", parents=[common],
                        help="every law against every named disturbance on the same seeds: scorecard.csv, a table, a heat map")
    sc.add_argument("scenario", help="path or bundled name")
    sc.add_argument("--laws", help="laws, comma separated: dobc, law7, eso, pi, python (default the scenario's "
                                   "[scorecard] laws: dobc,eso,pi,law7)")
    sc.add_argument("--disturbances", help="disturbance names, comma separated (default: every variant: exosystem, "
                                           "mismatch, turbulence, gust and the [scorecard.variants])")
    sc.add_argument("--seeds", help="seeds: 1-16, 1,5,9 or 3 (default the scenario's [scorecard] seeds, 1-16)")
    sc.add_argument("--plant", help="override every run's plant.kind")
    sc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="set a key path of the file format in every cell (repeatable; one value each), "
                         "e.g. --set transient=40 for a later evaluation window")
    _add_executor_arguments(sc)
    sc.add_argument("--out", type=Path, help="output directory (default runs/<scenario name>-scorecard/)")
    sc.add_argument("--resume", action="store_true", help="keep the rows of DIR/runs.csv and run only the missing runs")
    sc.add_argument("--force", action="store_true", help="replace an existing scorecard directory")
    sc.add_argument("--junit", type=Path, metavar="FILE", help="also write a JUnit XML report (one case per cell)")
    sc.add_argument("--allow-unproven", action="store_true", help="also run the cells whose law the gate refuses")


def scorecard(args, signals, argv: list[str]) -> int:
    """consensus-mj scorecard: gate the cells, run them as one sweep, print the table, write the files."""
    signals.import_quietly(*PIPELINE)
    from .cli import _error
    from .io.outputs import check_output_path, make_directories, write_text
    from .io.scorecard import check_junit_path, default_scorecard_dir, junit_xml, markdown_table, run_scorecard
    from .io.signals import signal_exit
    from .spec.points import set_values
    from .spec.scenario import load_scenario
    from .spec.scorecard import scorecard_plan

    with signals.interruptible():
        if args.junit is not None:
            check_output_path(args.junit, what="JUnit report")
        scenario, _ = set_values(load_scenario(args.scenario), args.set, command="scorecard")
        plan = scorecard_plan(scenario, laws=args.laws, disturbances=args.disturbances, seeds=args.seeds, plant=args.plant)
        if args.junit is not None:
            check_junit_path(args.junit, args.out if args.out is not None else default_scorecard_dir(scenario))
    bar = _bar(args, len(plan), str(scenario.name), unit="run")

    def progress(done: int, planned: int) -> None:
        if bar is not None:
            bar.update(done - bar.n)

    try:
        outcome = run_scorecard(scenario, plan, out=args.out, workers=args.workers, scheduler=args.scheduler,
                                resume=args.resume, force=args.force, allow_unproven=args.allow_unproven, argv=argv,
                                should_stop=signals.pending, interruptible=signals.interruptible, on_progress=progress,
                                log=lambda t: _say(args, t))
    finally:
        if bar is not None:
            bar.close()
    sweep_outcome = outcome.sweep
    if sweep_outcome is not None and sweep_outcome.interrupted_by:
        _error(f"scorecard interrupted by {sweep_outcome.interrupted_by}: {len(sweep_outcome.rows)} of "
               f"{sweep_outcome.planned} runs in {sweep_outcome.directory / 'runs.csv'} (finish with --resume)")
        return signal_exit(sweep_outcome.interrupted_by)
    if sweep_outcome is not None and sweep_outcome.worker_lost:
        _error(f"scorecard stopped: {sweep_outcome.worker_lost}: {len(sweep_outcome.rows)} of {sweep_outcome.planned} "
               f"runs in {sweep_outcome.directory / 'runs.csv'} (finish with --resume)")
        return 1
    _say(args, markdown_table(outcome.rows))
    if sweep_outcome is not None and "window" in sweep_outcome.summary:
        from .io.sweepout import window_line

        ran = sweep_outcome.summary["overall"]["metrics"]["rms_after_transient"].get("count", 0)
        _say(args, window_line(sweep_outcome.summary["window"], runs=ran).strip())
    _say(args, f"wrote {outcome.directory / 'scorecard.csv'}" + (f", {outcome.figure}" if outcome.figure else ""))
    if outcome.figure_note:
        _error(f"heat map not written: {outcome.figure_note}")
    if args.junit is not None:
        make_directories(args.junit.parent)
        write_text(args.junit, junit_xml(outcome.rows, scenario=str(scenario.name)))
        _say(args, f"wrote {args.junit}")
    return _failed_stdout()


COMMANDS = {
    "run": simulate,
    "compare": simulate,
    "analyze": analyze,
    "schema": schema,
    "plot": plot,
    "render": render,
    "check": check,
    "sweep": sweep,
    "list": list_scenarios,
    "show": show,
    "init": init,
    "scorecard": scorecard,
}
