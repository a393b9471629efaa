"""Differential-drive team on MuJoCo: DOBC (26) against law (7), and sensitivity.

Runs the paper's four-robot case (paper-case2-dobc) on wheeled robots
(``plant.robot = "diff_drive"``, built programmatically until the scenario
schema accepts the keys) with and without the observer from the same set-up,
for the default parameters and one-at-a-time changes of ``handle_offset``,
``wheel_kv`` and ``friction``, and prints the tracking rms after the
transient, the ratio and the end status.

Usage::

    PYTHONPATH=. python benchmarks/diffdrive_sweep.py [--duration 60] [--scenario paper-case2-dobc]
"""

from __future__ import annotations

import argparse
import sys

from consensus_mj import load_scenario
from consensus_mj.plants.diff_drive_scenarios import diff_drive_scenario
from consensus_mj.plants.mujoco import DIFF_DRIVE_DEFAULTS
from consensus_mj.sim.pipeline import execute, prepare_setup

VARIANTS = [
    {},
    {"handle_offset": 0.04}, {"handle_offset": 0.16},
    {"wheel_kv": 0.001}, {"wheel_kv": 0.01}, {"wheel_kv": 0.03},
    {"friction": 0.6}, {"friction": 1.5},
]


def run(base, params):
    prepared = prepare_setup(diff_drive_scenario(base, **params).realize(), plant="mujoco")
    out = {}
    for label, flag in (("dobc", True), ("open", False)):
        result = execute(prepared, dobc=flag)
        diverged = [e.text for e in result.events if e.kind == "diverged"]
        out[label] = (result.metrics.tracking.rms_after_transient, result.status, diverged[0] if diverged else "")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--scenario", default="paper-case2-dobc")
    args = parser.parse_args()
    base = load_scenario(args.scenario).replace(duration=args.duration)
    print(f"{args.scenario}, {args.duration:g} s, defaults {DIFF_DRIVE_DEFAULTS}")
    print(f"{'change':<22} {'DOBC rms [m]':>13} {'law (7) rms [m]':>16} {'ratio':>6}  status / first divergence")
    fmt = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
    for params in VARIANTS:
        out = run(base, params)
        (rd, sd, ed), (ro, so, eo) = out["dobc"], out["open"]
        ratio = f"{ro / rd:.2f}" if rd and ro else "-"
        label = ", ".join(f"{k}={v:g}" for k, v in params.items()) or "defaults"
        print(f"{label:<22} {fmt(rd):>13} {fmt(ro):>16} {ratio:>6}  dobc {sd} {ed} | open {so} {eo}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
