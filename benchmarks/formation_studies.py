"""Monte-Carlo studies of robots that occupy space: the safety filter on and off, over many seeds.

Sweeps ``formation-swap`` (four point masses in two head-on swaps; each seed
draws the leader's start) and ``formation-50`` (50 robots reassembling into a
turning formation under turbulence and delay; each seed draws the graph and
the turbulence) with ``safety.enabled = true, false``, on every core, and
prints per setting: runs, runs with a robot-robot contact, runs whose
clearance went below zero, the smallest clearance (min and 5th percentile),
the filter's active fraction (p50), runs with a deadlocked robot, and the
sweep's wall time. The claim checked: with the filter on, no contact and no
clearance below zero in any run; with it off, the robots collide.

Usage::

    python benchmarks/formation_studies.py [--swap-seeds 1-1000] [--fifty-seeds 1-256] [--out runs/studies]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _sweep(name: str, seeds: str, out: Path) -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "consensus_mj", "sweep", name, "--seeds", seeds, "--set",
                    "safety.enabled=true,false", "--out", str(out), "--force", "-q"], check=True)
    return time.perf_counter() - started


def _table(out: Path) -> list[dict]:
    rows = list(csv.DictReader(open(out / "runs.csv", encoding="utf-8")))
    found = []
    for flag in ("true", "false"):
        part = [r for r in rows if r["safety.enabled"] == flag]
        clearance = np.array([float(r["min_clearance"]) for r in part])
        contacts = np.array([float(r["contact_periods"]) for r in part])
        active = [float(r["filter_active_fraction"]) for r in part if r["filter_active_fraction"]]
        deadlocks = np.array([float(r["deadlocks"] or 0) for r in part])
        found.append({"filter": flag == "true", "runs": len(part), "not_ok": sum(r["status"] != "ok" for r in part),
                      "contact_runs": int((contacts > 0).sum()), "negative_clearance_runs": int((clearance < 0).sum()),
                      "min_clearance": float(clearance.min()), "min_clearance_p5": float(np.percentile(clearance, 5)),
                      "filter_active_fraction_p50": float(np.median(active)) if active else None,
                      "deadlock_runs": int((deadlocks > 0).sum()),
                      "rms_p95": float(np.percentile([float(r["rms_after_transient"]) for r in part], 95))})
    return found


def _filter_share() -> float:
    """The filter's share of one formation-50 run's loop time: the filter's calls timed around the library's function."""
    from consensus_mj import simulate
    from consensus_mj.control import safety

    spent = [0.0]
    original = safety.filter_commands

    def timed(*args, **kwargs):
        started = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - started

    safety.filter_commands = timed
    try:
        m = simulate("formation-50").metrics
    finally:
        safety.filter_commands = original
    return spent[0] / m.wall_time_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--swap-seeds", default="1-1000")
    parser.add_argument("--fifty-seeds", default="1-256")
    parser.add_argument("--out", type=Path, default=Path("runs/studies"))
    args = parser.parse_args()
    results = {}
    for name, seeds in (("formation-swap", args.swap_seeds), ("formation-50", args.fifty_seeds)):
        if not seeds:
            continue
        out = args.out / name
        wall = _sweep(name, seeds, out)
        results[name] = {"seeds": seeds, "wall_s": wall, "settings": _table(out)}
        print(f"{name} (seeds {seeds}, filter on and off): {wall:.1f} s on this machine")
        for row in results[name]["settings"]:
            print(f"  filter {'on ' if row['filter'] else 'off'}: {row['runs']} runs ({row['not_ok']} not ok), "
                  f"{row['contact_runs']} with contacts, {row['negative_clearance_runs']} with clearance < 0, "
                  f"min clearance {row['min_clearance']:.4f} m (p5 {row['min_clearance_p5']:.4f} m), filter active "
                  f"p50 {row['filter_active_fraction_p50']}, {row['deadlock_runs']} with a deadlock, rms p95 {row['rms_p95']:.3g} m")
    share = _filter_share()
    results["filter_share_formation_50"] = share
    print(f"formation-50, seed 1, filter on: the filter took {100 * share:.1f} % of the loop's wall time")
    Path("benchmarks/results_formation.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
