"""The consensus-mj command: parse, call the services, map their outcome to an exit code.

Exit status: 0 done; 1 a write fault or an unexpected error (one line;
outputs complete before it are kept, status ``error``); 2 bad input or a
missing environment (one line, nothing written); 3 the run diverged;
130 / 143 interrupted by SIGINT / SIGTERM.

Only the standard library is imported at start-up: numpy, scipy, mujoco,
rerun and matplotlib are imported by the commands that need them, so
``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import NoReturn

from . import __version__

__all__ = ["main"]

DEFAULT_SCENARIO = "paper-case2-dobc"
DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"
FLAGS = {"plant.kind": "--plant", "seed": "--seed", "duration": "--duration"}

log = logging.getLogger("consensus_mj")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2)."""

    def error(self, message: str) -> NoReturn:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _viewer_url(text: str) -> str:
    """``--connect``'s URL: a URL, not a word (a scenario name after --connect is a mistake)."""
    if "://" not in text or any(c in text for c in "\n\r\t ") or not text.isprintable():
        raise argparse.ArgumentTypeError(f"expected a viewer URL such as {DEFAULT_VIEWER}, got {text!r}")
    return text


def _simulation_flags(parser: argparse.ArgumentParser, *, default_out: str) -> None:
    """Flags shared by run and compare."""
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help=f"path or bundled name (default {DEFAULT_SCENARIO})")
    parser.add_argument("--plant", help="override the scenario's plant.kind (ideal or mujoco)")
    parser.add_argument("--out", type=Path, help=f"output directory (default {default_out})")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--duration", type=float, help="override the duration [s] (the evaluation window keeps its fraction)")
    _set_flag(parser)
    parser.add_argument("--force", action="store_true", help="replace an existing output directory as a whole")
    parser.add_argument("--allow-unproven", action="store_true", help="run a law the gate refuses (recorded as an event)")
    parser.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    parser.add_argument("--connect", nargs="?", const=DEFAULT_VIEWER, type=_viewer_url, metavar="URL",
                        help=f"also stream the recording to a running rerun viewer (default {DEFAULT_VIEWER})")
    _render_flags(parser)
    parser.add_argument("--render", action="store_true", help="also render the MuJoCo camera offscreen to video.mp4 (needs EGL and PyAV)")


def _set_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="set a key path of the file format (repeatable; one value each: sweep takes several)")


def _render_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--render-size", default="960x540", metavar="WxH", help="video size in pixels (default 960x540)")
    parser.add_argument("--render-fps", type=float, default=25.0, metavar="FPS", help="video frame rate (default 25)")


def _parser() -> argparse.ArgumentParser:
    # -q / -v work before or after the command; SUPPRESS keeps a subcommand from resetting what came before it.
    common = _Parser(add_help=False)  # a parent of the subcommands' _Parser (it never parses itself)
    verbosity = common.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="print only errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="print the pipeline's stages with timings")
    parser = _Parser(prog="consensus-mj", parents=[common],
                     description="DOBC consensus tracking of a time-varying reference on MuJoCo robot teams.",
                     epilog="Exit status: 0 done, 1 error, 2 bad input, 3 diverged, 130/143 SIGINT/SIGTERM.")
    parser.add_argument("--version", action="version", version=f"consensus-mj {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    run = sub.add_parser("run", parents=[common], help="simulate a scenario and write its run directory")
    _simulation_flags(run, default_out="runs/<scenario name>/")
    run.add_argument("--no-dobc", action="store_true", help="run law (7) without the disturbance observer")
    cmp_ = sub.add_parser("compare", parents=[common], help="run a scenario with DOBC on and off into one recording")
    _simulation_flags(cmp_, default_out="runs/<scenario name>-compare/")
    ana = sub.add_parser("analyze", parents=[common], help="print the certificate of the loop a scenario runs")
    ana.add_argument("scenario", help="path or bundled name")
    ana.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ana.add_argument("--seed", type=int, help="override the scenario's seed (generated graphs)")
    ana.add_argument("--plant", help="override the scenario's plant.kind")
    ana.add_argument("--no-dobc", action="store_true", help="the certificate of law (7) without the observer")
    _set_flag(ana)
    ana.add_argument("--network", action="store_true",
                     help="also scan the delay margin and the critical loss rate over their whole ranges (seconds to a minute)")
    chk = sub.add_parser("check", parents=[common], help="run scenarios against their [regression] bounds")
    chk.add_argument("scenarios", nargs="*", help="paths or bundled names (default: every bundled scenario)")
    chk.add_argument("--junit", type=Path, metavar="FILE", help="also write a JUnit XML report")
    plot = sub.add_parser("plot", parents=[common], help="write PNG figures in the style of the paper's Figures 2-5")
    plot.add_argument("run_dir", type=Path, help="a run, compare or sweep directory")
    plot.add_argument("--out", type=Path, help="where to write the PNGs (default RUN_DIR/figures/)")
    ren = sub.add_parser("render", parents=[common], help="render an existing MuJoCo run's camera to video.mp4 (and add it to recording.rrd)")
    ren.add_argument("run_dir", type=Path, help="a run or compare directory of the mujoco plant")
    _render_flags(ren)
    sub.add_parser("schema", parents=[common], help="print the JSON Schema of the scenario file format")
    sub.add_parser("list", parents=[common], help="list the bundled scenarios")
    shw = sub.add_parser("show", parents=[common], help="print a bundled scenario's TOML (or a file's)")
    shw.add_argument("scenario", help="bundled name or path")
    ini = sub.add_parser("init", parents=[common], help="copy a bundled scenario (and its robot's MJCF) to start your own")
    ini.add_argument("name", help="bundled scenario name (consensus-mj list)")
    ini.add_argument("dir", nargs="?", type=Path, default=Path("."), help="where to put the copy (default: here)")
    ini.add_argument("--force", action="store_true", help="overwrite files of the same names")
    from .commands import add_scorecard_parser, add_sweep_parser

    add_sweep_parser(sub, common)
    add_scorecard_parser(sub, common)
    return parser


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
    for level_value, name in ((logging.WARNING, "warning"), (logging.INFO, "info"), (logging.DEBUG, "debug")):
        logging.addLevelName(level_value, name)


def _error(message: str) -> None:
    text = "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in message)
    try:
        print(f"consensus-mj: error: {text}", file=sys.stderr, flush=True)
    except OSError:
        pass  # stderr itself is gone: the exit code is all that is left


def main(argv: list[str] | None = None) -> int:
    # First of all: from here on a signal is an orderly stop (only the interpreter's own start-up is not covered).
    from .io.signals import SignalGuard

    signals = SignalGuard()
    signals.install()
    from . import _start

    for name in _start.EARLY:  # came while the command's modules were imported
        signals.received(name)
    try:
        args = _parser().parse_args(argv)
        args.quiet, args.verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
        _configure_logging(logging.INFO if args.verbose else logging.ERROR if args.quiet else logging.WARNING)
        return _dispatch(args, signals, sys.argv if argv is None else ["consensus-mj", *argv])
    finally:
        if argv is not None:
            signals.restore()  # in-process callers (tests, scripts) get their handlers back
        else:
            # The work is done and written. Finalization resets Python-level handlers to the default
            # and can take a second; a signal then would kill the process with complete outputs.
            signals.ignore()


def _dispatch(args, signals, argv: list[str]) -> int:
    from . import commands
    from .core.errors import ConsensusError, Interrupted, exit_code

    try:
        return commands.COMMANDS[args.command](args, signals, argv)
    except BrokenPipeError:
        sys.stderr.close()  # stdout closed early (piped into head): not an error of ours
        return 0
    except Interrupted as stop:
        _error(f"interrupted by {stop.signal_name}; nothing written")
        return stop.exit_code
    except ConsensusError as error:
        _error(str(error))
        return exit_code(error)
    except OSError as error:  # stdout or stderr on a full or closed device, and the like
        _error(f"{getattr(error, 'filename', None) or 'output'}: {error.strerror or error}")
        return 1
    except Exception as error:  # noqa: BLE001 - the last resort: one line, never a traceback
        _error(f"internal error: {type(error).__name__}: {error} (please report it)")
        return 1
