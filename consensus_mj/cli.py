"""The consensus-mj command: run, compare, check, analyze, plot, schema.

Exit status: 0 done; 1 an exception or a write error stopped the work
(outputs so far are written); 2 bad input (one line on stderr, nothing
written); 3 the run diverged; 130 / 143 interrupted by SIGINT / SIGTERM.

Only the standard library is imported here at start-up: numpy, scipy,
mujoco, rerun and matplotlib are imported by the commands that need them,
so ``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
from pathlib import Path

from . import __version__

__all__ = ["main"]

DEFAULT_SCENARIO = "paper-case2-dobc"
DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"
PLANT_CHOICES = ("ideal", "mujoco")
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}

log = logging.getLogger("consensus_mj")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    # -q / -v work before or after the command; SUPPRESS keeps a subcommand
    # from resetting what was given before it.
    common = argparse.ArgumentParser(add_help=False)
    verbosity = common.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="print only errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log the pipeline's stages")

    parser = _Parser(
        prog="consensus-mj",
        description="DOBC consensus tracking of a time-varying reference on MuJoCo robot teams.",
        epilog="Exit status: 0 done, 1 error, 2 bad input, 3 diverged, 130/143 SIGINT/SIGTERM.",
        parents=[common],
    )
    parser.add_argument("--version", action="version", version=f"consensus-mj {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    run = sub.add_parser("run", parents=[common], help="simulate a scenario and write its run directory")
    _simulation_flags(run, default_out="runs/<scenario name>/")
    run.add_argument("--no-dobc", action="store_true", help="run law (7) without the disturbance observer")

    cmp_ = sub.add_parser("compare", parents=[common], help="run a scenario with DOBC on and off into one recording")
    _simulation_flags(cmp_, default_out="runs/<scenario name>-compare/")
    _render_flags(run), _render_flags(cmp_), _render_parser(sub, common)

    chk = sub.add_parser("check", parents=[common], help="run scenarios against their [regression] bounds")
    chk.add_argument("scenarios", nargs="*", help="paths or bundled names (default: every bundled scenario)")
    chk.add_argument("--junit", type=Path, metavar="FILE", help="also write a JUnit XML report")

    ana = sub.add_parser("analyze", parents=[common], help="print the paper's stability conditions for a scenario")
    ana.add_argument("scenario", help="path or bundled name")
    ana.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ana.add_argument("--seed", type=int, help="override the scenario's seed (generated graphs)")

    plot = sub.add_parser("plot", parents=[common], help="write PNG figures in the style of the paper's Figures 2-5")
    plot.add_argument("run_dir", type=Path, help="a run or compare directory (trajectory*.npz, metrics.json)")
    plot.add_argument("--out", type=Path, help="where to write the PNGs (default RUN_DIR/figures/)")

    sub.add_parser("schema", parents=[common], help="print the JSON Schema of the scenario file format")
    _sweep_parser(sub, common)
    return parser


def _simulation_flags(parser: argparse.ArgumentParser, *, default_out: str) -> None:
    """Flags shared by run and compare."""
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help=f"path or bundled name (default {DEFAULT_SCENARIO})")
    parser.add_argument("--plant", choices=PLANT_CHOICES, help="override the scenario's plant.kind")
    parser.add_argument("--out", type=Path, help=f"output directory (default {default_out})")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, help="override the duration [s] (the evaluation window keeps its fraction)")
    parser.add_argument("--force", action="store_true", help="replace an existing output directory as a whole")
    parser.add_argument("--allow-unproven", action="store_true", help="run gains outside the proven region (recorded as an event)")
    parser.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    parser.add_argument(
        "--connect", nargs="?", const=DEFAULT_VIEWER, metavar="URL",
        help=f"also stream the recording to a running rerun viewer (default {DEFAULT_VIEWER})",
    )


# ------------------------------------------------------------------ signals --


class _Signals:
    """SIGINT / SIGTERM: remember the first; raise only while starting up.

    During start-up (loading, proofs, building the plant) nothing is held,
    so the first signal raises :class:`Interrupted`. The loop polls
    :meth:`pending` instead, and while outputs are written signals are only
    remembered. A second signal never raises: an orderly stop stays orderly.
    """

    def __init__(self) -> None:
        self.first: str | None = None
        self.count = 0  # signals received
        self.raising = False
        self._previous: dict = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum, _frame) -> None:
        from .sim.loop import Interrupted

        name = signal.Signals(signum).name
        self.count += 1
        if self.first is not None:
            return
        self.first = name
        if self.raising:
            self.raising = False
            raise Interrupted(name)

    def pending(self) -> str | None:
        return self.first

    @contextlib.contextmanager
    def interruptible(self):
        """Start-up: the first signal raises Interrupted (at once if one came already)."""
        from .sim.loop import Interrupted

        if self.first is not None:
            raise Interrupted(self.first)
        self.raising = True
        try:
            yield
        finally:
            self.raising = False


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def _configure_logging(level: int) -> None:
    """``consensus-mj: warning: ...`` lines on stderr for the package's loggers."""
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("consensus-mj: %(levelname)s: %(message)s"))
        log.addHandler(handler)
        log.propagate = False
    log.setLevel(level)
    logging.addLevelName(logging.WARNING, "warning")
    logging.addLevelName(logging.INFO, "info")
    logging.addLevelName(logging.DEBUG, "debug")


def main(argv: list[str] | None = None) -> int:
    # First of all: from here on a signal is an orderly stop (only the
    # interpreter's own start-up, before this line, is not covered).
    signals = _Signals()
    signals.install()
    args = _parser().parse_args(argv)
    args.quiet, args.verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    _configure_logging(logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.WARNING)
    try:
        return _dispatch(args, signals, sys.argv if argv is None else ["consensus-mj", *argv])
    except BrokenPipeError:
        # stdout closed early (e.g. piped into head): not an error of ours.
        sys.stderr.close()
        return 0
    finally:
        if argv is not None:
            signals.restore()  # in-process callers (tests, scripts) get their handlers back
        else:
            # The command: the work is done and written. The interpreter's
            # finalization resets Python-level handlers to the default and can
            # take a second (extension modules, threads); a signal then would
            # kill the process (exit -15) with complete outputs. Ignore them
            # instead (finalization leaves SIG_IGN alone; blocking would not
            # do, other threads would still take the signal): the exit code stands.
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)


def _dispatch(args, signals: _Signals, argv: list[str]) -> int:
    from .io.outputs import OutputError
    from .sim.loop import Interrupted
    from .spec.scenario import ScenarioError

    try:
        if args.command == "schema":
            return _schema()
        if args.command == "analyze":
            with signals.interruptible():
                return _analyze(args)
        if args.command == "plot":
            from .io.figures import plot_run_dir  # matplotlib is an optional extra

            return plot_run_dir(args.run_dir, args.out, quiet=args.quiet)
        if args.command == "check":
            return _check(args, signals)
        if args.command == "sweep":
            return _sweep(args, signals, argv)
        if args.command == "render":
            return _render(args)
        return _simulate(args, signals, argv)
    except ScenarioError as error:
        _error(str(error))
        return EXIT_BAD_INPUT
    except OutputError as error:
        _error(str(error))
        return EXIT_BAD_INPUT
    except Interrupted as stop:
        _error(f"interrupted by {stop.signal_name}; nothing written")
        return _signal_exit(stop.signal_name)


def _signal_exit(name: str | None) -> int:
    """The exit code that names a signal (130 SIGINT, 143 SIGTERM)."""
    return EXIT_SIGNAL.get(name, 130)


def _error(message: str) -> None:
    print(f"consensus-mj: error: {_printable(message)}", file=sys.stderr)


def _printable(text: str) -> str:
    """``text`` with control characters escaped (names from files never reach the terminal raw)."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


def _say(args, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def _progress(args, total: int, label: str):
    """A tqdm bar on stderr when it is a terminal (and not -q), else None."""
    if args.quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="step", unit_scale=True, leave=False, file=sys.stderr, dynamic_ncols=True)


# ------------------------------------------------------------------ schema --


def _schema() -> int:
    import json

    from .spec.scenario import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0


# ------------------------------------------------------------------ analyze --


def _fmt_complex(z: list[float]) -> str:
    re, im = z
    return f"{re:.4g}" if abs(im) < 1e-9 else f"{re:.4g}{'+' if im > 0 else '-'}{abs(im):.4g}j"


def _fmt_bound(value: float) -> str:
    return "none (all real)" if value == float("inf") else f"{value:.3f}"


def _analyze(args) -> int:
    import json

    from .sim.pipeline import prepare
    from .sim.results import to_json

    prepared = prepare(args.scenario, seed=args.seed, allow_unproven=True, full_proof=True)
    report = prepared.proof.report
    if args.json:
        print(json.dumps(to_json(report), indent=2))
        return 0
    print(f"scenario {report['scenario']}: {report['agents']} agents, axes {', '.join(report['axes'])}, gamma = {report['gamma']:g}")
    rows = []
    for mode in report["modes"]:
        eig = mode["eigenvalues_Lbar"]
        shown = ", ".join(_fmt_complex(z) for z in eig[:6]) + (f", ... ({len(eig)} in all)" if len(eig) > 6 else "")
        rows.append([
            mode["name"], "yes" if mode["leader_reaches_all"] else "NO", _fmt_bound(mode["theorem4_bound_exact"]),
            _fmt_bound(mode["theorem4_bound_paper_form"]), f"{mode['theta_spectral_abscissa']:.4f}",
            shown + ("" if mode["used"] else "  (not used)"),
        ])
    print(_table(["mode", "reach", "bound (10) exact", "paper form", "Theta abscissa", "eig(L + B)"], rows, align="<<>>><"))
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
            " (Hurwitz is what (24) needs; docs/theory.md)"
        )
    _print_sampled(report)
    print(f"verdict: {report['verdict']}")
    return 0


def _fmt_opt(value, spec: str = ".4g") -> str:
    """A number, "inf", or "n/a" for a quantity not computed (size limit)."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if value == float("inf"):
        return "inf"
    if value == float("-inf"):
        return "-inf"
    return f"{value:{spec}}"


def _print_sampled(report: dict) -> None:
    """The sampled-data / continuous / switching sections of ``analyze`` as a table."""
    sd, ct, sw = report["sampled_data"], report["continuous"], report["switching"]
    print(
        f"sampled data: control period {sd['control_period']:g} s, intersample {sd['intersample']!r}, "
        f"plant: {sd['plant']}; schedule: {sd['schedule']}"
    )
    rows = [
        ["gamma bound per mode", _fmt_opt(ct["theorem4_bound_exact"]), _fmt_opt(sd["gamma_bound_per_mode"])],
        ["gamma bound for the schedule", _fmt_opt(ct["gamma_bound_schedule"]), _fmt_opt(sd["gamma_bound_schedule"])],
        ["growth rate at gamma [1/s]", _fmt_opt(ct["schedule_growth_rate_per_s"]), _fmt_opt(sd["schedule_growth_rate_per_s"])],
        ["common quadratic Lyapunov fn", _fmt_opt(sw["cqlf_continuous"]), _fmt_opt(sw["cqlf_sampled"])],
    ]
    print(_table(["", "continuous (paper)", "sampled (runs)"], rows, align="<>>"))
    radii = ", ".join(
        f"{m['name']} {r:.6f}" for m, r in zip(report["modes"], sd["spectral_radius_per_mode"]) if m["used"]
    )
    print(f"sampled spectral radius per mode: {radii}")
    print(
        f"dwell-time certificate (sampled): {_fmt_opt(sw['dwell_time_s'])} s; "
        f"shortest dwell in the run: {_fmt_opt(sw['min_dwell_in_run_s'])} s "
        "(n/a: not computed above the size limits, docs/sampled_data.md)"
    )


def _table(header: list[str], rows: list[list[str]], *, align: str) -> str:
    """Columns as wide as their widest cell, two spaces apart: values never run together."""
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows)]
    lines = []
    for row in [header, *rows]:
        cells = [f"{str(cell):{a}{w}}" for cell, a, w in zip(row, align, widths)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


# ------------------------------------------------------------- run, compare --


def _simulate(args, signals: _Signals, argv: list[str]) -> int:
    """run and compare: prepare (interruptible), loop (polled), write (signals held)."""
    from dataclasses import replace

    from .io.provenance import provenance
    from .io.rundir import RunDirectory
    from .sim.pipeline import compare, execute, make_plant, prepare, require_observer

    comparing = args.command == "compare"
    with signals.interruptible():
        prepared = prepare(args.scenario, plant=args.plant, seed=args.seed, duration=args.duration,
                           allow_unproven=args.allow_unproven)
        s = prepared.scenario
        if comparing:
            require_observer(prepared)  # before anything is written
        log.info("prepared %s: %s", s.name, prepared.proof.verdict)
        _check_render(args, prepared)
        plant = make_plant(prepared.setup, prepared.plant)  # builds (and for MuJoCo compiles) the team
    overrides = dict(prepared.overrides)
    if not comparing and args.no_dobc:
        overrides["dobc"] = False
    info = provenance(argv=argv, overrides=overrides)
    target = args.out or Path("runs") / (f"{s.name}-compare" if comparing else s.name)
    with RunDirectory(target, force=args.force) as rundir:
        for stale in rundir.removed_stale:
            log.warning("removed %s, left by a run that was killed", stale)
        _say(args, f"{s.name}: simulating {s.duration:g} s of {s.n_agents} agents on the {prepared.plant} plant -> {target}/")
        steps = s.n_control_steps() + 1
        bar = _progress(args, steps * (2 if comparing else 1), s.name)
        if comparing:
            offsets = {"dobc": 0, "open": steps}
            tick = None if bar is None else (lambda label, done: bar.update(offsets[label] + done - bar.n))
            results, combined = compare(prepared, plant=plant, progress=tick, should_stop=signals.pending)
            combined = replace(combined, provenance=info)
        else:
            tick = None if bar is None else (lambda done: bar.update(done - bar.n))
            result = execute(prepared, dobc=not args.no_dobc, plant=plant, progress=tick, should_stop=signals.pending)
            results, combined = {"": result}, None
        if bar is not None:
            bar.close()
        results = {label: _with_provenance(r, info) for label, r in results.items()}
        written, failure = _write_outputs(args, prepared, rundir, plant, results, signals)
        if signals.pending():
            results = {label: _interrupted_while_writing(r, signals.pending()) for label, r in results.items()}
        written_metrics, metrics_failure = _write_metrics(rundir, results, combined)
        failure = failure or metrics_failure
        written = written_metrics + written
        if written:  # keep what is complete; a directory with nothing in it is not kept
            rundir.commit()
    for label, result in results.items():
        _print_summary(args, result)
    if combined is not None and combined.dobc_improvement is not None and not args.quiet:
        print(f"DOBC improvement (rms open / rms DOBC): {combined.dobc_improvement:.1f}x")
    if written:
        _say(args, f"  wrote {target}/: {', '.join(written)}")
    return _exit_status(list(results.values()), signals, failure)


def _with_provenance(result, info: dict):
    from dataclasses import replace

    result.metrics = replace(result.metrics, provenance=info)
    return result


def _interrupted_while_writing(result, signal_name: str):
    """A run whose outputs were being written when a signal came did not finish as a process."""
    from dataclasses import replace

    from .sim.events import Event, EventKind

    if result.status != "ok":
        return result
    event = Event(result.metrics.simulated_time, EventKind.INTERRUPTED, f"interrupted by {signal_name} while writing outputs")
    events = [*result.metrics.events, event]
    result.status, result.interrupted_by, result.events = "interrupted", signal_name, events
    result.metrics = replace(result.metrics, status="interrupted", events=events)
    return result


def _write_outputs(args, prepared, rundir, plant, results: dict, signals: _Signals) -> tuple[list[str], str | None]:
    """trajectory*.npz, scenario.toml, model.xml, recording.rrd; stops at the first write error or signal.

    Returns the files written and the first error (one line), if any.
    """
    from .io.outputs import OutputError, write_bytes, write_npz, write_text

    out = rundir.path
    written: list[str] = []
    jobs = []
    for label, result in results.items():
        name = f"trajectory_{label}.npz" if label else "trajectory.npz"
        jobs.append((name, lambda path, result=result: write_npz(path, result.arrays())))
    jobs.append(("scenario.toml", lambda path: write_bytes(path, prepared.scenario.source_bytes)))
    model_xml = getattr(plant, "model_xml", None)
    if model_xml is not None:
        # The compiled team as built, so a run can be inspected and reproduced.
        jobs.append(("model.xml", lambda path: write_text(path, model_xml)))
    jobs += _render_jobs(args, prepared, results)
    if not args.no_record or args.connect is not None:
        jobs.append(("recording.rrd", lambda path: _record(args, prepared, path, results)))
    seen = signals.count
    for name, job in jobs:
        if signals.count > seen and name == "recording.rrd":
            break  # a signal while writing: stop promptly, keep the arrays, skip the recording
        try:
            if job(out / name) is not False:
                written.append(name)
        except OutputError as error:
            return written, f"{rundir.final_name(str(error))} (outputs written before it are kept)"
    return written, None


def _record(args, prepared, path: Path, results: dict) -> bool:
    from .io.recording import write_recording  # the only module that imports rerun

    names = {"": "DOBC" if results[next(iter(results))].dobc else "law (7), no observer",
             "dobc": "DOBC (26) + observer (21)", "open": "law (7), no observer"}
    runs = [(f"{label}/" if label else "", names[label], result) for label, result in results.items()]
    videos = _rendered(args, path.parent, results)
    for warning in write_recording(None if args.no_record else path, prepared, runs, connect=args.connect, videos=videos):
        log.warning("%s", warning)
    return not args.no_record


def _write_metrics(rundir, results: dict, combined) -> tuple[list[str], str | None]:
    from dataclasses import replace

    from .io.outputs import OutputError, write_json

    if combined is not None:
        data = replace(combined, runs={label: r.metrics for label, r in results.items()}).to_json()
    else:
        data = results[""].metrics.to_json()
    try:
        write_json(rundir.path / "metrics.json", data)
    except OutputError as error:
        return [], rundir.final_name(str(error))
    return ["metrics.json"], None


def _exit_status(results: list, signals: _Signals, failure: str | None) -> int:
    if signals.pending():
        return _signal_exit(signals.pending())
    for result in results:
        if result.status == "interrupted":
            return _signal_exit(result.interrupted_by)
    if failure is not None:
        _error(failure)
        return EXIT_ERROR
    for result in results:
        if result.status == "error":
            _error(f"{result.events[-1].text} (outputs so far were written)")
            return EXIT_ERROR
    if any(result.status == "diverged" for result in results):
        return EXIT_DIVERGED
    return 0


def _num(value, spec: str = ".4f") -> str:
    if value is None:
        return "-"
    if spec == ".4f" and 0 < abs(value) < 1e-3:
        return format(value, ".2e")
    if spec == ".4f" and abs(value) >= 1e5:
        return format(value, ".4g")
    return format(value, spec)


def _print_summary(args, result) -> None:
    if args.quiet:
        return
    m = result.metrics
    tr, dist = m.tracking, m.disturbance
    print(f"{m.scenario}: plant {m.plant}, DOBC {'on' if m.dobc else 'off'}, seed {m.seed}, {m.agents} agents, status {m.status}")
    w = m.transient_s
    rows = [
        [f"rms |x - x0| after {w:g} s [m]", _num(tr.rms_after_transient), *[_num(tr.per_axis[a].rms_after_transient) for a in m.axes]],
        ["max |x - x0| at the end [m]", _num(tr.max_abs_final), *[_num(tr.per_axis[a].max_abs_final) for a in m.axes]],
        [f"rms |d - dhat| after {w:g} s [m/s]", _num(dist.rms_estimation_error_after_transient),
         *[_num(dist.per_axis_rms_estimation_error[a]) for a in m.axes]],
        [f"settling time ({tr.settling_tolerance:g} m) [s]", _num(tr.settling_time, ".2f"), *["" for _ in m.axes]],
    ]
    table = _table(["", "all", *m.axes], rows, align="<" + ">" * (1 + len(m.axes)))
    print("\n".join("  " + line for line in table.splitlines()))
    print(
        f"  {m.control_steps} control steps, {m.physics_steps} physics steps, "
        f"wall {m.wall_time_s:.2f} s ({_num(m.real_time_factor, '.0f')}x real time)"
    )
    for event in result.events:
        if event.kind.value in ("diverged", "interrupted", "error"):
            print(f"  {event.text} at t = {event.t:.2f} s")


# ------------------------------------------------------------------- render --


def _render_flags(parser: argparse.ArgumentParser, *, flag: bool = True) -> None:
    """--render (run, compare) and its size and frame rate."""
    if flag:
        parser.add_argument("--render", action="store_true", help="also render the MuJoCo camera offscreen to video.mp4 (needs EGL or OSMesa and PyAV)")
    parser.add_argument("--render-size", default="960x540", metavar="WxH", help="video size in pixels (default 960x540)")
    parser.add_argument("--render-fps", type=float, default=25.0, metavar="FPS", help="video frame rate (default 25)")


def _render_parser(sub, common) -> None:
    ren = sub.add_parser("render", parents=[common], help="render an existing run's MuJoCo camera to video.mp4 (and add it to recording.rrd)")
    ren.add_argument("run_dir", type=Path, help="a run or compare directory of the mujoco plant (model.xml, trajectory*.npz)")
    _render_flags(ren, flag=False)


def _render_options(args) -> tuple[tuple[int, int], float]:
    import math

    from .io.video import parse_size
    from .spec.scenario import ScenarioError

    try:
        size = parse_size(args.render_size)
    except ValueError as error:
        raise ScenarioError(f"--render-size: {error}") from None
    if not (math.isfinite(args.render_fps) and 0 < args.render_fps <= 240):
        raise ScenarioError(f"--render-fps: expected a frame rate in (0, 240], got {args.render_fps:g}")
    return size, args.render_fps


def _check_render(args, prepared) -> None:
    """Before simulating: --render needs the mujoco plant, valid options, GL and PyAV (exit 2 otherwise)."""
    if not getattr(args, "render", False):
        return
    from .io.video import RenderFailed, probe
    from .spec.scenario import ScenarioError

    _render_options(args)
    if prepared.plant != "mujoco":
        raise ScenarioError("--render: needs the mujoco plant (the video replays the run through its MuJoCo model)")
    try:
        probe()
    except RenderFailed as error:
        raise ScenarioError(f"--render: {error}") from None


def _render_jobs(args, prepared, results: dict) -> list:
    """The video job of _write_outputs (after trajectory*.npz and model.xml, before recording.rrd)."""
    if not getattr(args, "render", False):
        return []
    from .io.outputs import OutputError
    from .io.video import RenderFailed, render_videos, video_name

    size, fps = _render_options(args)

    def job(path: Path) -> None:
        try:
            for line in render_videos(path.parent, size=size, fps=fps, labels=list(results), axes=list(prepared.scenario.axes)):
                log.info("%s", line)
        except RenderFailed as error:
            raise OutputError(f"{path.parent}: rendering failed: {error}") from None

    return [(", ".join(video_name(label) for label in results), job)]


def _rendered(args, run_dir: Path, results: dict) -> dict:
    """{recording root: video file} of the videos rendered for this run."""
    if not getattr(args, "render", False):
        return {}
    from .io.video import video_name

    found = {label: run_dir / video_name(label) for label in results}
    return {(f"{label}/" if label else ""): path for label, path in found.items() if path.is_file()}


def _render(args) -> int:
    """consensus-mj render RUN_DIR: video(s) of an existing run; recording.rrd gets them too."""
    import time

    from .io.video import RenderFailed, render_videos

    size, fps = _render_options(args)
    start = time.perf_counter()
    try:
        lines = render_videos(args.run_dir, size=size, fps=fps)
    except RenderFailed as error:
        _error(str(error))
        return EXIT_BAD_INPUT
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
        _say(args, f"  added {', '.join(p.name for p in videos.values())} to {recording} ({time.perf_counter() - start:.1f} s)")
    return 0


# -------------------------------------------------------------------- check --


def _check(args, signals: _Signals) -> int:
    from .check import check_scenario, format_rows, write_junit
    from .resources import bundled_scenario_names
    from .sim.loop import Interrupted
    from .sim.pipeline import prepare
    from .spec.scenario import load_scenario

    with signals.interruptible():
        names = args.scenarios or bundled_scenario_names()
        scenarios = [load_scenario(name) for name in names]  # every file is validated before any run
    bar = None
    if not args.quiet and sys.stderr.isatty() and len(scenarios) > 1:
        from tqdm import tqdm

        bar = tqdm(total=len(scenarios), unit="scenario", leave=False, file=sys.stderr)
    rows = []
    try:
        for scenario in scenarios:
            if bar is not None:
                bar.set_description(scenario.name)
            with signals.interruptible():
                prepared = prepare(scenario)
            rows.extend(check_scenario(prepared, should_stop=signals.pending))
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
        return _signal_exit(signals.pending())
    print(format_rows(rows))
    if args.junit is not None:
        write_junit(args.junit, rows)
        _say(args, f"wrote {args.junit}")
    return 0 if all(row.passed for row in rows) else EXIT_ERROR


# -------------------------------------------------------------------- sweep --


def _sweep_parser(sub, common) -> None:
    import os

    sw = sub.add_parser("sweep", parents=[common], help="Monte-Carlo sweep: a scenario over seeds and swept keys")
    sw.add_argument("scenario", help="path or bundled name")
    sw.add_argument("--seeds", default=None, help="seeds: 1-256, 1,5,9 or 3 (default: the scenario's seed)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="sweep a key path of the file format over values (repeatable: the sweep is the product)")
    sw.add_argument("--plant", choices=PLANT_CHOICES, help="override every point's plant.kind")
    sw.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: CPU count; 1 runs in this process)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run the batches on a Dask distributed cluster (tcp://HOST:PORT)")
    sw.add_argument("--out", type=Path, help="output directory (default runs/<scenario name>-sweep/)")
    sw.add_argument("--resume", action="store_true", help="keep the rows of DIR/runs.csv and run only the missing points")
    sw.add_argument("--record-worst", action="store_true", help="re-run the point with the largest rms into DIR/worst/ (recording included)")
    sw.add_argument("--compare", action="store_true", help="also run every point without the observer: dobc_improvement column")
    sw.add_argument("--allow-unproven", action="store_true", help="run points whose gains are outside the proven region")


def _sweep(args, signals: _Signals, argv: list[str]) -> int:
    """sweep: validate every point (interruptible), run batches (signals polled), rows rewritten atomically."""
    import os
    import time

    from .io.outputs import OutputError, write_bytes, write_json
    from .io.provenance import provenance
    from .io.rundir import lock_directory
    from .io.sweepout import columns, read_runs_csv, summary, value_text, write_runs_csv
    from .sim.sweep import METRICS, check_points, make_points, sweep_rows
    from .spec.points import plan_points
    from .spec.scenario import ScenarioError, load_scenario

    if args.workers < 1:
        raise ScenarioError(f"--workers: expected an integer >= 1, got {args.workers}")
    with signals.interruptible():
        scenario = load_scenario(args.scenario)
        plan = plan_points(args.seeds if args.seeds is not None else str(scenario.seed), args.set)
        points = make_points(scenario, plan, plant=args.plant)  # every point validated before anything runs
        for kind in {p.scenario.plant.kind for p in points}:
            check_points([p for p in points if p.scenario.plant.kind == kind], kind, allow_unproven=args.allow_unproven)
    keys = plan.keys
    header = columns(keys, METRICS, args.compare)
    target = args.out or Path("runs") / f"{scenario.name}-sweep"
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: exists and is not a directory")
    csv_path = target / "runs.csv"
    if csv_path.exists() and not args.resume:
        raise OutputError(f"{target}: a sweep is there already (pass --resume to finish it, or --out DIR)")
    lock = lock_directory(target, target / ".sweep.lock", writer="sweep")

    def key_of(values, seed) -> tuple:
        return tuple(value_text(v) for v in values) + (str(seed),)

    index_of = {key_of(p.values, p.seed): p.index for p in points}
    rows: dict[int, dict] = {}
    if args.resume and csv_path.exists():
        old_header, old_rows = read_runs_csv(csv_path)
        if old_header != header:
            os.close(lock)
            raise OutputError(f"{csv_path}: its columns {old_header} are not this sweep's {header} (same --set keys and --compare?)")
        for row in old_rows:
            at = index_of.get(tuple(row[k] for k in keys) + (row["seed"],))
            if at is not None and row.get("status") in ("ok", "diverged", "error"):
                rows[at] = row
    todo = [p for p in points if p.index not in rows]
    info = provenance(argv=argv, overrides={k: v for k, v in (("plant", args.plant), ("seeds", args.seeds), ("set", args.set)) if v})
    by_index = {p.index: p for p in points}

    def as_row(index: int, result: dict) -> dict:
        p = by_index[index]
        return {**{k: value_text(v) for k, v in zip(keys, p.values)}, "seed": p.seed, **result}

    def flush() -> None:
        write_runs_csv(csv_path, header, [rows[i] for i in sorted(rows)])

    try:
        write_bytes(target / "scenario.toml", scenario.source_bytes)
        write_json(target / "provenance.json", info)
        _say(args, f"{scenario.name}: sweeping {len(points)} runs ({len(todo)} to do) on "
                   f"{args.scheduler or f'{args.workers} worker(s)'} -> {target}/")
        bar = None
        if not args.quiet and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(total=len(points), initial=len(points) - len(todo), desc=scenario.name, unit="run",
                       leave=False, file=sys.stderr, dynamic_ncols=True)

        def on_rows(batch_rows) -> None:
            for index, result in batch_rows:
                rows[index] = as_row(index, result)
            flush()  # complete rows only, atomically
            if bar is not None:
                bar.update(len(batch_rows))

        started = time.perf_counter()
        _, stopped = sweep_rows(todo, workers=args.workers, scheduler=args.scheduler, compare=args.compare,
                                should_stop=signals.pending, on_rows=on_rows)
        if bar is not None:
            bar.close()
        flush()
        metrics = [*METRICS, *(["dobc_improvement"] if args.compare else [])]
        ordered = [rows[i] for i in sorted(rows)]
        data = summary([{**r, "status": str(r.get("status"))} for r in ordered], keys, metrics)
        data.update({"scenario": scenario.name, "planned_runs": len(points), "complete": len(rows) == len(points),
                     "swept_keys": list(keys), "seeds": args.seeds, "provenance": info})
        write_json(target / "summary.json", data)
        elapsed = time.perf_counter() - started
    finally:
        os.close(lock)
    if stopped:
        _error(f"sweep interrupted by {stopped}: {len(rows)} of {len(points)} rows written to {csv_path} (finish with --resume)")
        return _signal_exit(stopped)
    overall = data["overall"]
    rms = overall["metrics"]["rms_after_transient"]
    _say(args, f"  {len(todo)} runs in {elapsed:.1f} s; {overall['failed']} not ok; rms after transient "
               f"p50 {_num(rms['p50'])}, p95 {_num(rms['p95'])}, max {_num(rms['max'])} m")
    if args.record_worst:
        return _record_worst(args, signals, scenario, points, rows, target)
    return 0


def _record_worst(args, signals: _Signals, scenario, points, rows: dict, target: Path) -> int:
    """Run the point with the largest rms_after_transient again as a full run directory DIR/worst/."""
    import tempfile

    def rms(i: int) -> float:
        try:
            return float(rows[i].get("rms_after_transient") or "nan")
        except (TypeError, ValueError):
            return float("nan")

    candidates = [i for i in rows if rms(i) == rms(i)]
    if not candidates:
        _error("--record-worst: no run has an rms_after_transient")
        return EXIT_ERROR
    worst = max(candidates, key=rms)
    point = next(p for p in points if p.index == worst)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{scenario.name}.toml"
        path.write_bytes(point.scenario.source_bytes)  # the point as a scenario file (seed and swept keys set)
        run_args = ["run", str(path), "--out", str(target / "worst"), "--force"]
        if point.scenario.plant.kind != scenario.plant.kind or args.plant:
            run_args += ["--plant", point.scenario.plant.kind]
        if args.allow_unproven:
            run_args.append("--allow-unproven")
        if args.quiet:
            run_args.append("-q")
        _say(args, f"  worst run: point {worst} (seed {point.seed}, rms {rms(worst):.4g} m) -> {target / 'worst'}/")
        return _simulate(_parser().parse_args(run_args), signals, ["consensus-mj", *run_args])
