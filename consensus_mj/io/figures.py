"""``consensus-mj plot``: PNG figures in the style of the paper's Figures 2-5.

Needs the optional extra ``plot`` (matplotlib); reads a run, compare or
sweep directory (checked: :mod:`consensus_mj.io.runread`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..colors import PLOTTED_AGENTS, agent_colors
from ..core.enums import RunStatus
from .markdown import LAW_NAMES
from .outputs import OutputRefused, check_output_path, make_directories, write_bytes
from ..core.errors import MissingEnvironment, WriteFault
from .runread import StoredRun, UnreadableRun, load_run_dir

__all__ = ["plot_run_dir", "plot_sweep_dir"]

DPI = 120
ERROR_FLOOR = 1e-6  # m: log plots draw smaller errors at this value
DISTURBANCE_WINDOW_S = 20.0  # Figure 4 shows the start: the estimates converge in a few seconds
# The leader x0 on the figures' white background: black, dashed (the paper's style; no agent is black).
LEADER_FIGURE_COLOR = "black"
# Colours and names of a comparison's runs.
COMPARE_STYLES = {"dobc": "tab:blue", "open": "tab:red"}


def _pyplot() -> Any:
    """matplotlib.pyplot on the headless Agg back-end, or a one-line MissingEnvironment naming the extra."""
    try:
        import matplotlib

        matplotlib.use("Agg")  # headless
        import matplotlib.pyplot as plt
    except ImportError:
        raise MissingEnvironment("consensus-mj plot needs matplotlib: python -m pip install -e '.[plot]'") from None
    return plt


def _shown_note(n: int) -> str:
    """" (agents 1-10 of 1000 shown)" when not every agent is drawn."""
    return f" (agents 1-{PLOTTED_AGENTS} of {n} shown)" if n > PLOTTED_AGENTS else ""


def _title(run: StoredRun) -> str:
    law = LAW_NAMES[run.law]
    return f"{run.scenario} ({run.plant.value}, {law})"


def _mkdir(out: Path) -> None:
    """The figures' directory: made if missing; one that is a symlink (or not a directory) is refused."""
    if out.is_symlink():
        raise OutputRefused(f"{out}: is a symlink: refusing to write the figures there (give the directory it points to)")
    if out.exists() and not out.is_dir():
        raise OutputRefused(f"{out}: exists and is not a directory: refusing to write the figures there")
    if out.is_dir():
        for entry in sorted(out.glob("*.png")):  # every figure's place checked before the first is written
            check_output_path(entry, what="figure")
    try:
        make_directories(out)
    except OSError as error:
        raise WriteFault(f"{out}: cannot create directory ({error.strerror or error})") from None


def _save(fig: Any, path: Path) -> Path:
    """The figure as PNG, rendered in memory and written atomically, only where nothing or a regular file is."""
    import io

    check_output_path(path, what="figure")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, format="png")
    write_bytes(path, buffer.getvalue())
    return path


def _positions(plt: Any, run: StoredRun, out: Path) -> Path:
    """Figures 2, 3, 5: each shown agent's position and the reference x0, one panel per axis."""
    a, n = run.arrays, run.agents
    colors, gold = agent_colors(n) / 255.0, LEADER_FIGURE_COLOR
    fig, panels = plt.subplots(len(run.axes), 1, figsize=(8, 2.8 * len(run.axes)), sharex=True, squeeze=False)
    for k, axis in enumerate(run.axes):
        ax = panels[k, 0]
        for i in range(min(n, PLOTTED_AGENTS)):
            ax.plot(a["t"], a["x"][:, i, k], color=colors[i], lw=1.2, label=f"agent {i + 1}")
        ax.plot(a["t"], a["x_ref"][:, k], color=gold, lw=2.2, ls="--", label="reference $x_0$")
        ax.set_ylabel(f"position {axis} [m]")
        ax.grid(alpha=0.3)
    panels[0, 0].set_title(f"States tracking: {_title(run)}{_shown_note(n)}", fontsize=10)
    panels[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    panels[-1, 0].set_xlabel("time [s]")
    return _save(fig, out / f"positions_{run.name}.png")


def _disturbance(plt: Any, run: StoredRun, out: Path) -> Path:
    """Figure 4: the disturbance d and the DOBC's estimate d_hat over the first seconds."""
    a, n = run.arrays, run.agents
    t = a["t"]
    colors = agent_colors(n) / 255.0
    shown = range(min(n, PLOTTED_AGENTS))
    window = min(float(t[-1]), DISTURBANCE_WINDOW_S)
    early = t <= window
    fig, panels = plt.subplots(len(run.axes), 1, figsize=(8, 2.6 * len(run.axes)), sharex=True, squeeze=False)
    for k, axis in enumerate(run.axes):
        ax = panels[k, 0]
        d = a["d"][early][:, :, k]
        if n > 1 and np.ptp(d, axis=1).max() <= 1e-9 * max(float(np.abs(d).max()), 1e-300):  # one wind for the team
            ax.plot(t[early], d[:, 0], color="0.55", lw=4.0, label="$d$, every agent")
        else:
            for i in shown:
                ax.plot(t[early], d[:, i], color=colors[i], lw=3.0, alpha=0.4, label=f"$d$ agent {i + 1}")
        for i in shown:
            ax.plot(t[early], a["d_hat"][early, i, k], color=colors[i], lw=1.2, label=f"$\\hat d$ agent {i + 1}")
        ax.set_ylabel(f"$d$, $\\hat d$ ({axis}) [m/s]")
        ax.grid(alpha=0.3)
    span = "the whole run" if window >= t[-1] else f"first {window:g} s"
    panels[0, 0].set_title(f"Disturbance d (wide) and each agent's DOBC estimate, {span}: {run.scenario}{_shown_note(n)}",
                           fontsize=9)
    # Below the plots: the lines fill the panels.
    panels[-1, 0].legend(*panels[0, 0].get_legend_handles_labels(), loc="upper center", bbox_to_anchor=(0.5, -0.32),
                         fontsize=7, ncol=min(8, 2 * len(shown)), frameon=False)
    panels[-1, 0].set_xlabel("time [s]")
    return _save(fig, out / f"disturbance_{run.name}.png")


def _error(plt: Any, run: StoredRun, out: Path) -> Path:
    """The team rms tracking error per axis on a log scale, with the evaluation window's start."""
    a = run.arrays
    err = np.abs(a["x"] - a["x_ref"][:, None, :])  # (T, n, A)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for k, axis in enumerate(run.axes):
        ax.semilogy(a["t"], np.maximum(np.sqrt(np.mean(err[:, :, k] ** 2, axis=1)), ERROR_FLOOR), lw=1.4, label=f"team rms, {axis}")
    ax.axvline(run.transient_s, color="0.5", ls="--", lw=1, label="evaluation window")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("$|x_i - x_0|$ rms [m]")
    ax.set_title(f"Tracking error: {_title(run)}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, out / f"error_{run.name}.png")


def _paths(plt: Any, run: StoredRun, out: Path) -> Path:
    """Top-down paths on the first two axes (dots: starts; star: the leader's start)."""
    a, n, axes = run.arrays, run.agents, run.axes
    colors, gold = agent_colors(n) / 255.0, LEADER_FIGURE_COLOR
    shown = range(min(n, PLOTTED_AGENTS))
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    for i in shown:
        ax.plot(a["x"][:, i, 0], a["x"][:, i, 1], color=colors[i], lw=0.9, alpha=0.85, label=f"agent {i + 1}")
        ax.plot(a["x"][0, i, 0], a["x"][0, i, 1], "o", color=colors[i], ms=4)
    ax.plot(a["x_ref"][:, 0], a["x_ref"][:, 1], color=gold, lw=1.6, ls="--", label="leader $x_0$", zorder=3)
    ax.plot(a["x_ref"][0, 0], a["x_ref"][0, 1], "*", color=gold, ms=12, markeredgecolor="k", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{axes[0]} [m]")
    ax.set_ylabel(f"{axes[1]} [m]")
    ax.set_title(f"Paths, top-down (dots: starts): {_title(run)}{_shown_note(n)}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=2 if len(shown) > 5 else 1)
    return _save(fig, out / f"paths_{run.name}.png")


def _compare(plt: Any, runs: list[StoredRun], out: Path) -> Path:
    """``error_compare.png``: the team rms |x - x0| of the DOBC and the open run in one log plot."""
    fig, ax = plt.subplots(figsize=(8, 3.4))
    for run in runs:
        a = run.arrays
        err = np.sqrt(np.mean(np.sum((a["x"] - a["x_ref"][:, None, :]) ** 2, axis=2), axis=1))  # (T,)
        rms = run.rms_after_transient
        note = "" if rms is None else f": rms {rms:.3g} m after {run.transient_s:g} s"
        ax.semilogy(a["t"], np.maximum(err, ERROR_FLOOR), lw=1.5, color=COMPARE_STYLES.get(run.name),
                    label=f"{LAW_NAMES[run.law]}{note}")
    ax.axvline(runs[0].transient_s, color="0.5", ls="--", lw=1, label="evaluation window")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("team rms $|x_i - x_0|$ [m]")
    ax.set_title(f"DOBC vs no observer, same disturbance and initial state: {runs[0].scenario}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, out / "error_compare.png")


def plot_run_dir(run_dir: Path, out: Path | None = None, *, quiet: bool = False) -> int:
    """Write the figures of a run, compare or sweep directory (:func:`plot_sweep_dir` for a sweep).

    Per run (``<label>`` is ``dobc`` or ``open``, a single run's by its law):
    ``positions_<label>.png``, ``disturbance_<label>.png`` (DOBC runs),
    ``error_<label>.png``, ``paths_<label>.png`` (two axes or more); a
    comparison adds ``error_compare.png``.

    Parameters
    ----------
    run_dir : Path
    out : Path, optional
        Where to write (default ``run_dir/figures``).
    quiet : bool
        Do not print the line naming the files written.

    Returns
    -------
    int
        0 (the command's exit status); the files written are named on stdout unless ``quiet``.

    Raises
    ------
    MissingEnvironment
        matplotlib is not installed (exit 2).
    UnreadableRun
        A corrupt or foreign run directory (:mod:`consensus_mj.io.runread`; exit 2); nothing is written.
    WriteFault
        A directory or file that cannot be written (exit 1).
    """
    plt = _pyplot()
    run_dir = Path(run_dir)
    if (run_dir / "runs.csv").is_file():  # a sweep directory
        return plot_sweep_dir(run_dir, out, quiet=quiet)
    out = Path(out) if out is not None else run_dir / "figures"
    runs = load_run_dir(run_dir)  # before creating `out`: nothing is written for a corrupt directory
    _mkdir(out)
    written = []
    for run in runs:
        written.append(_positions(plt, run, out))
        if run.dobc:
            written.append(_disturbance(plt, run, out))
        written.append(_error(plt, run, out))
        if len(run.axes) >= 2:
            written.append(_paths(plt, run, out))
        plt.close("all")
    if len(runs) > 1:
        written.append(_compare(plt, runs, out))
        plt.close("all")
    if not quiet:
        print(f"wrote {out}/: {', '.join(p.name for p in written)}")
    return 0


def _values(rows: list[dict], metric: str) -> np.ndarray:
    """The numbers of one runs.csv column (empty cells skipped)."""
    return np.array([float(r[metric]) for r in rows if r.get(metric) not in (None, "")], dtype=float)


# Each sweep metric: its name on an axis, its unit, whether larger is worse, and the [regression] bound on it.
SWEEP_METRICS = {
    "rms_after_transient": ("rms |x - x0| after the transient", "m", True, ("max_rms_after_transient", "max_p95_rms_after_transient")),
    "max_abs_after_transient": ("max |x - x0| after the transient", "m", True, ()),
    "settling_time": ("settling time", "s", True, ("max_settling_time",)),
    "rms_after_settling": ("rms |x - x0| after settling", "m", True, ()),
    "rms_estimation_error": ("rms d - d_hat after the transient", "m/s", True, ("max_disturbance_rms",)),
    "dobc_improvement": ("DOBC improvement (rms open / rms DOBC)", "x", False, ("min_dobc_improvement",)),
}
CONSTANT_RTOL = 1e-3  # a metric whose runs differ by less than this (relative) is reported as a constant


def _bounds(sweep_dir: Path) -> dict[str, float]:
    """The ``[regression]`` bounds of the sweep's scenario.toml (none when it cannot be read)."""
    from ..spec.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(sweep_dir / "scenario.toml").regression.bounds()
    except (ScenarioError, OSError):
        return {}


def _histogram(plt: Any, metric: str, data: np.ndarray, total: int, bounds: dict[str, float], out: Path) -> Path:
    """One metric over the ok runs: a histogram with p50, p95, the worst run and the regression bounds marked.

    A metric (nearly) equal in every run is a constant, said so in words, not a
    histogram of rounding noise on an offset axis.
    """
    label, unit, larger_worse, keys = SWEEP_METRICS.get(metric, (metric, "", True, ()))
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    title = f"{label}: {data.size} runs ok of {total}"
    if data.size and np.ptp(data) <= CONSTANT_RTOL * max(abs(float(np.mean(data))), 1e-300):
        limits = "".join(f"\nregression bound {key} = {bounds[key]:g} {unit}" for key in keys if key in bounds)
        ax.text(0.5, 0.5, f"constant over the {data.size} runs:\n{float(np.mean(data)):.6g} {unit}\n"
                f"(spread {np.ptp(data):.2g} {unit}, below {CONSTANT_RTOL:g} of it){limits}", ha="center", va="center",
                transform=ax.transAxes, fontsize=11)
        ax.set_axis_off()
    elif data.size:
        ax.hist(data, bins=min(40, max(5, data.size // 4)), color="#4c72b0", alpha=0.85)
        worst = float(np.max(data) if larger_worse else np.min(data))
        for value, style, name in ((np.percentile(data, 50), ("0.2", "-"), "p50"), (np.percentile(data, 95), ("0.2", "--"), "p95"),
                                   (worst, ("tab:red", "-"), "worst run")):
            ax.axvline(value, color=style[0], ls=style[1], lw=1.4, label=f"{name} {value:.4g} {unit}")
        for key in keys:
            if key in bounds:
                ax.axvline(bounds[key], color="tab:orange", ls=":", lw=2.0, label=f"regression bound {key} = {bounds[key]:g} {unit}")
        ax.legend(fontsize=7)
        ax.ticklabel_format(axis="x", useOffset=False)
    ax.set_xlabel(f"{label} [{unit}]")
    ax.set_ylabel("runs")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    return _save(fig, out / f"hist_{metric}.png")


def _check_sweep_rows(sweep_dir: Path, keys: list[str], *, compare: bool, quiet: bool) -> None:
    """Every row of ``runs.csv`` as ``--resume`` checks it (one line naming the first bad one); a note when the
    sweep is not complete (no ``summary.json`` yet, or it says so)."""
    import json
    import sys

    from .sweepout import read_sweep_rows

    path = sweep_dir / "runs.csv"
    rows = read_sweep_rows(path, keys, compare=compare)
    if not rows:
        raise UnreadableRun(f"{path}: no rows yet: nothing to plot")
    try:
        summary = json.loads((sweep_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        summary = None
    planned = summary.get("planned_runs") if isinstance(summary, dict) else None
    if quiet or (isinstance(summary, dict) and summary.get("complete") is True):
        return
    of = f" of {planned} planned" if isinstance(planned, int) else ""
    why = "summary.json says it is incomplete" if isinstance(summary, dict) else "it has no summary.json"
    print(f"note: {sweep_dir}: an unfinished sweep ({why}): plotting its {len(rows)} row(s){of}", file=sys.stderr)


def plot_sweep_dir(sweep_dir: Path, out: Path | None = None, *, quiet: bool = False) -> int:
    """A sweep directory: a histogram per metric, and per swept key a box plot of each metric against its values.

    Returns 0; raises as :func:`plot_run_dir` (a ``runs.csv`` that cannot be read or has no ``seed`` and
    ``status`` columns: :class:`~consensus_mj.core.errors.BadInput`).
    """
    from .sweepout import read_runs_csv

    plt = _pyplot()
    sweep_dir = Path(sweep_dir)
    out = Path(out) if out is not None else sweep_dir / "figures"
    header, rows = read_runs_csv(sweep_dir / "runs.csv")
    # Columns: the swept keys, seed, status, the metrics, wall_time_share_s (io/sweepout.columns).
    if "seed" not in header or "status" not in header:
        raise UnreadableRun(f"{sweep_dir / 'runs.csv'}: not a consensus-mj sweep (no seed and status columns)")
    keys = header[: header.index("seed")]
    _check_sweep_rows(sweep_dir, keys, compare="dobc_improvement" in header, quiet=quiet)
    metrics = [c for c in header[header.index("status") + 1 :] if c not in ("wall_time_share_s", "wall_time_s", "proven")]
    ok = [r for r in rows if r.get("status") == RunStatus.OK and r.get("proven", "yes") == "yes"]  # as summary.json
    bounds = _bounds(sweep_dir)
    _mkdir(out)
    written = []
    for metric in metrics:
        written.append(_histogram(plt, metric, _values(ok, metric), len(rows), bounds, out))
        label, unit, _, _ = SWEEP_METRICS.get(metric, (metric, "", True, ()))
        for key in keys:
            levels = list(dict.fromkeys(r[key] for r in rows))
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.boxplot([_values([r for r in ok if r[key] == level], metric) for level in levels])
            ax.set_xticks(range(1, len(levels) + 1), levels)
            ax.set_xlabel(key)
            ax.set_ylabel(f"{label} [{unit}]")
            ax.ticklabel_format(axis="y", useOffset=False)
            ax.grid(alpha=0.3)
            safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in key)
            written.append(_save(fig, out / f"box_{metric}_by_{safe}.png"))
        plt.close("all")
    if not quiet:
        print(f"wrote {out}/: {', '.join(p.name for p in written)}")
    return 0
