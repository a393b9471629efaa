"""Run directories: checked before any work, built beside the target, swapped in whole, one writer at a time.

A run writes into a sibling temporary directory ``.<name>.partial-<pid>``;
:meth:`RunDirectory.commit` moves it into place (an earlier run's directory,
with ``--force``, is moved aside first and then deleted), so nothing of an
earlier run survives and a killed run never leaves a half-filled target. A
lock file ``.<name>.lock`` beside the target, held with ``fcntl.flock`` for
the whole run, refuses a second writer (a run or a sweep); stale partial
directories of killed runs are removed by the next run into the same target.

:func:`check_target` says, before anything is simulated, whether a target
can be written and swapped into place; :func:`write_run` writes one run's (or
a comparison's) outputs in the order that keeps them consistent.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import stat
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..core.enums import EventKind, RunStatus
from ..core.errors import BadInput, WriteFault
from ..sim.events import Event
from ..sim.pipeline import Prepared
from ..sim.results import CompareMetrics, RunResult
from .markdown import SweepRank
from .outputs import OutputRefused, make_directories, write_bytes, write_json, write_npz, write_text
from .signals import SignalGuard

__all__ = ["RunDirectory", "lock_directory", "check_target", "OutputOptions", "Written", "write_run", "lock_name"]

MAX_COMPONENT = 200  # bytes of one path component (the lock and partial names add about 30)
MAX_PATH = 4096 - 96  # bytes of a whole target: Linux's PATH_MAX less the partial directory and file names inside


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_name(target: Path) -> Path:
    """The one lock file of a run or sweep directory: ``.<name>.lock`` beside it."""
    return target.parent / f".{target.name}.lock"


def lock_directory(target: Path, *, writer: str) -> int:
    """Create the directory of ``target``'s lock (:func:`lock_name`) and hold an exclusive ``flock`` on it; the descriptor.

    Raises
    ------
    BadInput
        Another writer holds it ("another run or sweep is writing this directory").
    WriteFault
        The directory or lock file cannot be made: one line naming ``target``.
    """
    lock = lock_name(target)
    try:
        make_directories(lock.parent)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as error:
        raise WriteFault(f"{target}: cannot create output directory ({error.strerror or error})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        os.close(fd)
        if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise BadInput(f"{target}: another run or sweep is writing this directory (lock {lock}); "
                           f"this {writer} was not started") from None
        raise WriteFault(f"{target}: cannot lock output directory ({error.strerror or error})") from None
    return fd


def check_target(target: Path, *, force: bool) -> None:
    """Refuse, before any work, a run directory that cannot be written and swapped into place.

    Raises
    ------
    BadInput
        An existing target without ``force``, a target that is a symlink or not a
        directory, a name that cannot be a directory of its own (``/``, ``.``,
        ``..``), a component longer than :data:`MAX_COMPONENT` bytes, a path longer
        than :data:`MAX_PATH` bytes, or a parent
        that is not a directory.
    """
    target = Path(target)
    name = target.name
    if name in ("", ".", "..") or str(target) in ("/", "."):
        raise BadInput(f"--out {target}: expected a directory of its own (a new or replaceable name), got {str(target)!r}")
    too_long = next((p for p in target.parts if len(os.fsencode(p)) > MAX_COMPONENT), None)
    if too_long is not None:
        raise BadInput(f"--out: a path component of {len(os.fsencode(too_long))} bytes is longer than {MAX_COMPONENT}")
    length = len(os.fsencode(os.path.abspath(target)))
    if length > MAX_PATH:
        raise BadInput(f"--out: a path of {length} bytes is longer than {MAX_PATH} (room is kept for the files inside)")
    try:
        info = os.lstat(target)
    except FileNotFoundError:
        info = None
    except OSError as error:
        raise BadInput(f"{target}: cannot use as the output directory ({error.strerror or error})") from None
    if info is not None:
        if stat.S_ISLNK(info.st_mode):
            raise OutputRefused(f"{target}: is a symlink: refusing to replace it (give the directory it points to)")
        if not stat.S_ISDIR(info.st_mode):
            raise OutputRefused(f"{target}: exists and is not a directory")
        if not force:
            raise BadInput(f"{target}: output directory exists (pass --force to replace it, or --out DIR)")
    parent = target.parent
    for ancestor in [parent, *parent.parents]:
        if ancestor.exists() or ancestor.is_symlink():
            if not ancestor.is_dir():
                raise BadInput(f"{target}: {ancestor} is not a directory")
            break


class RunDirectory:
    """The output directory of one run (a context manager).

    Parameters
    ----------
    target : Path
        Where the run's files end up.
    force : bool
        Replace an existing ``target`` as a whole.

    Attributes
    ----------
    path : Path
        The temporary directory to write into until :meth:`commit`.
    removed_stale : list of str
        Partial directories of killed runs removed on entry.
    """

    def __init__(self, target: Path, *, force: bool) -> None:
        self.target = Path(target)
        self.force = force
        self.path: Path | None = None
        self.removed_stale: list[str] = []
        self._lock_fd: int | None = None
        self._lock_created = False
        self._made: list[Path] = []
        self._committed = False

    def __enter__(self) -> "RunDirectory":
        target = self.target
        check_target(target, force=self.force)
        self._lock_created = not os.path.lexists(lock_name(target))
        self._made = _missing_ancestors(target.parent)  # made for the lock: removed again if nothing is written
        self._lock_fd = lock_directory(target, writer="run")
        self._remove_stale()
        self.path = target.parent / f".{target.name}.partial-{os.getpid()}"
        try:
            if self.path.exists():
                shutil.rmtree(self.path)
            self.path.mkdir()
        except OSError as error:
            self._unlock()
            raise WriteFault(f"{target}: cannot create output directory ({error.strerror or error})") from None
        return self

    def _remove_stale(self) -> None:
        """Delete partial and old directories left by killed runs (we hold the lock)."""
        for prefix in (f".{self.target.name}.partial-", f".{self.target.name}.old-"):
            for stale in self.target.parent.glob(prefix + "*"):
                pid = stale.name[len(prefix):]
                if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                    shutil.rmtree(stale, ignore_errors=True)
                    self.removed_stale.append(stale.name)

    def final_name(self, message: str) -> str:
        """``message`` with the temporary directory named as the target (what users know)."""
        return message.replace(str(self.path), str(self.target)) if self.path is not None else message

    def commit(self) -> Path:
        """Move the written directory into place; return the target."""
        target, old = self.target, None
        assert self.path is not None, "commit() outside the with block"
        try:
            if os.path.lexists(target):
                if not self.force:
                    raise BadInput(f"{target}: output directory appeared during the run (pass --force to replace it)")
                old = target.parent / f".{target.name}.old-{os.getpid()}"
                os.replace(target, old)
            os.replace(self.path, target)
        except OSError as error:
            raise WriteFault(f"{target}: cannot move the run into place ({error.strerror or error})") from None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._committed = True
        return target

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            if self._lock_created and not self._committed:
                # Nothing was written: leave nothing behind. Unlinked while still held, so no other writer can
                # lock the old file after us; a writer that opened it before gets LOCK_NB's refusal.
                with contextlib.suppress(OSError):
                    os.unlink(lock_name(self.target))
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None
            if not self._committed:
                for made in self._made:  # deepest first; rmdir removes only what stayed empty
                    with contextlib.suppress(OSError):
                        made.rmdir()

    def __exit__(self, *exc) -> None:
        try:
            if not self._committed and self.path is not None and self.path.exists():
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self._unlock()


def _missing_ancestors(directory: Path) -> list[Path]:
    """``directory`` and those of its parents that do not exist yet, deepest first."""
    missing = []
    for path in [directory, *directory.parents]:
        if os.path.lexists(path):
            break
        missing.append(path)
    return missing


# ------------------------------------------------------------------ writing --


@dataclass(frozen=True)
class OutputOptions:
    """What a run writes besides its metrics and arrays."""

    record: bool = True  # recording.rrd
    connect: str | None = None  # also stream the recording to this viewer URL
    render: tuple[tuple[int, int], float] | None = None  # video size and frame rate (MuJoCo runs)
    sweep_rank: SweepRank | None = None  # the run is a sweep's worst, recorded again: its summary says why


@dataclass
class Written:
    """What :func:`write_run` wrote and how the runs ended once written."""

    files: list[str]
    results: dict[str, RunResult]
    failure: str | None = None  # the first write fault, one line
    warnings: list[str] = field(default_factory=list)


def _with_status(result: RunResult, status: RunStatus, event: Event, *, interrupted_by: str | None = None) -> RunResult:
    """``result`` ended otherwise than its loop did (a signal or a fault while its outputs were written)."""
    result = _add_event(result, event)
    return replace(result, status=status, metrics=replace(result.metrics, status=status),
                   interrupted_by=interrupted_by if interrupted_by is not None else result.interrupted_by)


def _add_event(result: RunResult, event: Event) -> RunResult:
    events = [*result.metrics.events, event]
    return replace(result, events=events, metrics=replace(result.metrics, events=events))


def _jobs(runs: dict[str, tuple[Prepared, RunResult]], *, model_xml: str | None) -> list:
    """(file name, writer) in the order that keeps outputs consistent: arrays, inputs, model, video, recording."""
    jobs: list = []
    for label, (_, result) in runs.items():
        name = f"trajectory_{label}.npz" if label else "trajectory.npz"
        jobs.append((name, lambda path, result=result: write_npz(path, result.arrays())))
    first = next(iter(runs.values()))[0]
    jobs.append(("scenario.toml", lambda path: write_bytes(path, first.scenario.source_bytes)))
    if model_xml is not None:  # the compiled team as built, so a run can be inspected and reproduced
        jobs.append(("model.xml", lambda path: write_text(path, model_xml)))
    return jobs


def write_run(rundir: RunDirectory, runs: dict[str, tuple[Prepared, RunResult]], *, combined: CompareMetrics | None,
              model_xml: str | None, options: OutputOptions, provenance: dict,
              signals: SignalGuard | None = None) -> Written:
    """Write a run's (``{"": ...}``) or a comparison's (``{"dobc": ..., "open": ...}``) outputs into ``rundir``.

    Arrays, ``scenario.toml`` and ``model.xml`` first, then the video and the
    recording, ``metrics.json`` last. A write fault stops the writing (what
    is complete is kept) and the runs end with status ``error`` and an
    ``error`` event; a signal while writing skips the recording, keeps the
    arrays and ends the runs ``interrupted`` (a signal that stopped the loop
    ended its run already: the recording of what was simulated is written
    unless another signal comes). The directory is committed when anything
    was written.
    """
    runs = {label: (p, replace(r, metrics=replace(r.metrics, provenance=provenance))) for label, (p, r) in runs.items()}
    written = Written(files=[], results={label: r for label, (_, r) in runs.items()})
    out = rundir.path
    jobs = _jobs(runs, model_xml=model_xml)
    jobs += _media_jobs(runs, options, written, rename=rundir.final_name)
    # Signals the loop did not stop for: they came while writing (or after the loop's last poll).
    seen_by_loop = 1 if any(r.status == RunStatus.INTERRUPTED for r in written.results.values()) else 0
    for name, job in jobs:
        if signals is not None and signals.count > seen_by_loop and name in ("recording.rrd", "video"):
            break  # a signal while writing: stop promptly, keep the arrays, skip video and recording
        try:
            if job(out / name) is not False:
                written.files.append(name)
        except (WriteFault, OSError) as error:
            written.failure = f"{rundir.final_name(str(error))} (outputs written before it are kept)"
            break
    _final_statuses(written, signals)
    _write_metrics(rundir, written, combined)
    if written.files:  # keep what is complete; a directory with nothing in it is not kept
        rundir.commit()
    return written


def _media_jobs(runs: dict[str, tuple[Prepared, RunResult]], options: OutputOptions, written: Written, *,
                rename=lambda text: text) -> list:
    """The video (``options.render``) and recording jobs (``rename``: the temporary directory's name -> the target's)."""
    jobs: list = []
    if options.render is not None:
        jobs.append(("video", lambda path: _render(path.parent, runs, options, written, rename=rename)))
    if options.record or options.connect is not None:
        jobs.append(("recording.rrd", lambda path: _record(path, runs, options, written)))
    return jobs


def _render(run_dir: Path, runs, options: OutputOptions, written: Written, *, rename=lambda text: text) -> bool:
    """Render the MuJoCo camera to video; a failed render is a warning, never the recording's or the status's loss."""
    from .video import RenderFailed, render_videos, video_name

    assert options.render is not None  # _media_jobs renders only then
    size, fps = options.render
    axes = list(next(iter(runs.values()))[0].scenario.axes)
    try:
        render_videos(run_dir, size=size, fps=fps, labels=list(runs), axes=axes)
    except RenderFailed as error:
        for label in runs:
            (run_dir / video_name(label)).unlink(missing_ok=True)
        text = f"rendering failed, no video: {rename(str(error))}"
        written.warnings.append(text)
        for label, result in written.results.items():
            written.results[label] = _add_event(result, Event(result.metrics.simulated_time, EventKind.WARNING, text))
        return False
    written.files.extend(video_name(label) for label in runs)
    return False  # the video files are listed themselves


def _record(path: Path, runs, options: OutputOptions, written: Written) -> bool:
    from .recording import write_recording  # the only module that imports rerun
    from .video import video_name

    # Each run with its own certificate; the recording names them by their laws.
    entries = [(f"{label}/" if label else "", "", written.results[label], prepared.certificate)
               for label, (prepared, _) in runs.items()]
    videos = {(f"{label}/" if label else ""): path.parent / video_name(label) for label in runs
              if (path.parent / video_name(label)).is_file()}
    first = next(iter(runs.values()))[0]
    for warning in write_recording(path if options.record else None, first, entries, connect=options.connect, videos=videos,
                                   sweep_rank=options.sweep_rank):
        written.warnings.append(warning)
    return options.record


def _final_statuses(written: Written, signals: SignalGuard | None) -> None:
    """A run whose outputs failed or were interrupted did not finish as its loop did."""
    pending = signals.pending() if signals is not None else None
    for label, result in written.results.items():
        if written.failure is not None and result.status == RunStatus.OK:
            event = Event(result.metrics.simulated_time, EventKind.ERROR, f"error: {written.failure}")
            written.results[label] = _with_status(result, RunStatus.ERROR, event)
        elif pending and result.status == RunStatus.OK:
            event = Event(result.metrics.simulated_time, EventKind.INTERRUPTED, f"interrupted by {pending} while writing outputs")
            written.results[label] = _with_status(result, RunStatus.INTERRUPTED, event, interrupted_by=pending)


def _write_metrics(rundir: RunDirectory, written: Written, combined: CompareMetrics | None) -> None:
    if combined is not None:
        data = replace(combined, runs={label: r.metrics for label, r in written.results.items()}).to_json()
    else:
        data = written.results[""].metrics.to_json()
    assert rundir.path is not None  # the directory is entered
    try:
        write_json(rundir.path / "metrics.json", data)
    except WriteFault as error:
        written.failure = written.failure or rundir.final_name(str(error))
        return
    written.files.insert(0, "metrics.json")
