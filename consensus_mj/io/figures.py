"""``consensus-mj plot``: PNG figures in the style of the paper's Figures 2-5.

Needs the optional extra ``plot`` (matplotlib); reads a run directory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..colors import LEADER_COLOR, PLOTTED_AGENTS, agent_colors
from .outputs import OutputError
from .runread import load_run_dir

__all__ = ["plot_run_dir", "plot_sweep_dir"]



def _load(run_dir: Path) -> list[tuple[str, dict, dict]]:
    """[(label, arrays, metrics)] for a run or a compare directory (checked: :mod:`.runread`)."""
    return [(run.label or ("dobc" if run.metrics["dobc"] else "open"), run.arrays, run.metrics) for run in load_run_dir(run_dir)]


def _shown_note(n: int) -> str:
    """" (agents 1-10 of 1000 shown)" when not every agent is drawn."""
    return f" (agents 1-{PLOTTED_AGENTS} of {n} shown)" if n > PLOTTED_AGENTS else ""


def plot_run_dir(run_dir: Path, out: Path | None = None, *, quiet: bool = False) -> int:
    """Write ``positions_*``, ``disturbance_*``, ``error_*``, ``paths_*`` (x-y, two axes or more)
    and, for a compare directory, ``error_compare.png``; return 0."""
    try:
        import matplotlib

        matplotlib.use("Agg")  # headless
        import matplotlib.pyplot as plt
    except ImportError:
        raise OutputError("consensus-mj plot needs matplotlib: python -m pip install -e '.[plot]'") from None
    run_dir = Path(run_dir)
    if (run_dir / "runs.csv").is_file():  # a sweep directory
        return plot_sweep_dir(run_dir, out, quiet=quiet)
    out = Path(out) if out is not None else run_dir / "figures"
    runs = _load(run_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"{out}: cannot create directory ({error.strerror or error})") from None
    written = []
    for label, a, m in runs:
        axes = m["axes"]
        n = a["x"].shape[1]
        colors = agent_colors(n) / 255.0
        gold = LEADER_COLOR / 255.0
        shown = range(min(n, PLOTTED_AGENTS))
        title = f"{m['scenario']} ({m['plant']}, {'DOBC' if m['dobc'] else 'law (7) without observer'})"
        t = a["t"]

        fig, panels = plt.subplots(len(axes), 1, figsize=(8, 2.8 * len(axes)), sharex=True, squeeze=False)
        for k, axis in enumerate(axes):
            ax = panels[k, 0]
            for i in shown:
                ax.plot(t, a["x"][:, i, k], color=colors[i], lw=1.2, label=f"agent {i + 1}")
            ax.plot(t, a["x_ref"][:, k], color=gold, lw=2.2, ls="--", label="reference $x_0$")
            ax.set_ylabel(f"position {axis} [m]")
            ax.grid(alpha=0.3)
        panels[0, 0].set_title(f"States tracking: {title}{_shown_note(n)}", fontsize=10)
        panels[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
        panels[-1, 0].set_xlabel("time [s]")
        written.append(_save(fig, out / f"positions_{label}.png"))

        if m["dobc"]:
            fig, panels = plt.subplots(len(axes), 1, figsize=(8, 2.6 * len(axes)), sharex=True, squeeze=False)
            for k, axis in enumerate(axes):
                ax = panels[k, 0]
                window = min(float(t[-1]), 20.0)
                early = t <= window  # the estimates converge in a few seconds
                for i in shown:
                    ax.plot(t[early], a["d"][early, i, k], color=colors[i], lw=3.0, alpha=0.45, label=f"$d$ agent {i + 1}")
                    ax.plot(t[early], a["d_hat"][early, i, k], color=colors[i] * 0.6, lw=1.3, ls=":", label=f"$\\hat d$ agent {i + 1}")
                ax.set_ylabel(f"$d$, $\\hat d$ ({axis}) [m/s]")
                ax.grid(alpha=0.3)
            span = "the whole run" if window >= t[-1] else f"first {window:g} s"
            panels[0, 0].set_title(f"Disturbance (wide, light) and DOBC estimate (dotted), {span}: {m['scenario']}{_shown_note(n)}", fontsize=9)
            # Below the plots: the lines fill the panels.
            panels[-1, 0].legend(*panels[0, 0].get_legend_handles_labels(), loc="upper center", bbox_to_anchor=(0.5, -0.32),
                                 fontsize=7, ncol=min(8, 2 * len(shown)), frameon=False)
            panels[-1, 0].set_xlabel("time [s]")
            written.append(_save(fig, out / f"disturbance_{label}.png"))

        fig, ax = plt.subplots(figsize=(8, 3.2))
        err = np.abs(a["x"] - a["x_ref"][:, None, :])
        for k, axis in enumerate(axes):
            ax.semilogy(t, np.maximum(np.sqrt(np.mean(err[:, :, k] ** 2, axis=1)), 1e-6), lw=1.4, label=f"team rms, {axis}")
        ax.axvline(m["transient_s"], color="0.5", ls="--", lw=1, label="evaluation window")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("$|x_i - x_0|$ rms [m]")
        ax.set_title(f"Tracking error: {title}")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        written.append(_save(fig, out / f"error_{label}.png"))

        if len(axes) >= 2:  # top-down paths: the first two axes
            fig, ax = plt.subplots(figsize=(6.4, 6.0))
            for i in shown:
                ax.plot(a["x"][:, i, 0], a["x"][:, i, 1], color=colors[i], lw=0.9, alpha=0.85, label=f"agent {i + 1}")
                ax.plot(a["x"][0, i, 0], a["x"][0, i, 1], "o", color=colors[i], ms=4)
            ax.plot(a["x_ref"][:, 0], a["x_ref"][:, 1], color=gold, lw=1.6, ls="--", label="leader $x_0$", zorder=3)
            ax.plot(a["x_ref"][0, 0], a["x_ref"][0, 1], "*", color=gold, ms=12, markeredgecolor="k", label="start")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"{axes[0]} [m]")
            ax.set_ylabel(f"{axes[1]} [m]")
            ax.set_title(f"Paths, top-down (dots: starts): {title}{_shown_note(n)}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="best", ncol=2 if len(shown) > 5 else 1)
            written.append(_save(fig, out / f"paths_{label}.png"))
        plt.close("all")
    if len(runs) > 1:
        fig, ax = plt.subplots(figsize=(8, 3.4))
        styles = {"dobc": ("tab:blue", "DOBC (26) + observer (21)"), "open": ("tab:red", "law (7), no observer")}
        for label, a, m in runs:
            color, name = styles.get(label, (None, label))
            err = np.sqrt(np.mean(np.sum((a["x"] - a["x_ref"][:, None, :]) ** 2, axis=2), axis=1))
            rms = m["tracking"].get("rms_after_transient")
            note = "" if rms is None else f": rms {rms:.3g} m after {m['transient_s']:g} s"
            ax.semilogy(a["t"], np.maximum(err, 1e-6), lw=1.5, color=color, label=f"{name}{note}")
        ax.axvline(runs[0][2]["transient_s"], color="0.5", ls="--", lw=1, label="evaluation window")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("team rms $|x_i - x_0|$ [m]")
        ax.set_title(f"DOBC vs no observer, same disturbance and initial state: {runs[0][2]['scenario']}", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        written.append(_save(fig, out / "error_compare.png"))
        plt.close("all")
    if not quiet:
        print(f"wrote {out}/: {', '.join(p.name for p in written)}")
    return 0


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as error:
        raise OutputError(f"{path}: cannot write ({error.strerror or error})") from None
    return path


def plot_sweep_dir(sweep_dir: Path, out: Path | None = None, *, quiet: bool = False) -> int:
    """A sweep directory: a histogram per metric, and per swept key a box plot of each metric against its values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .sweepout import read_runs_csv

    sweep_dir = Path(sweep_dir)
    out = Path(out) if out is not None else sweep_dir / "figures"
    header, rows = read_runs_csv(sweep_dir / "runs.csv")
    keys = header[: header.index("seed")]
    metrics = [c for c in header[header.index("status") + 1 :] if c != "wall_time_s"]
    ok = [r for r in rows if r.get("status") == "ok"]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"{out}: cannot create directory ({error.strerror or error})") from None

    def values(selected, metric):
        return np.array([float(r[metric]) for r in selected if r.get(metric) not in (None, "")], dtype=float)

    written = []
    for metric in metrics:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        data = values(ok, metric)
        if data.size:
            ax.hist(data, bins=min(40, max(5, data.size // 4)), color="#4c72b0", alpha=0.85)
        ax.set_xlabel(metric)
        ax.set_ylabel("runs")
        ax.set_title(f"{metric}: {data.size} runs ok of {len(rows)}")
        ax.grid(alpha=0.3)
        written.append(_save(fig, out / f"hist_{metric}.png"))
        for key in keys:
            levels = list(dict.fromkeys(r[key] for r in rows))
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.boxplot([values([r for r in ok if r[key] == level], metric) for level in levels])
            ax.set_xticks(range(1, len(levels) + 1), levels)
            ax.set_xlabel(key)
            ax.set_ylabel(metric)
            ax.grid(alpha=0.3)
            safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in key)
            written.append(_save(fig, out / f"box_{metric}_by_{safe}.png"))
        plt.close("all")
    if not quiet:
        print(f"wrote {out}/: {', '.join(p.name for p in written)}")
    return 0
