"""Differential-drive team on MuJoCo: DOBC (26) against law (7), and sensitivity.

Runs ``diffdrive-team`` (the paper's Case 2 scaled by s = 0.1 on four wheeled
robots, docs/diff_drive.md) with and without the observer from the same
set-up, for the scenario's parameters and one-at-a-time changes of
``handle_offset``, ``wheel_kv`` and ``friction``, and prints the tracking rms
after the transient, the ratio, the largest commanded wheel speed and wheel
torque (caps 150 rad/s, 0.25 N m) and the end status. The first row is the
point-mass team on the same scaled scenario.

Usage::

    PYTHONPATH=. python benchmarks/diffdrive_sweep.py [--duration 60] [--scenario diffdrive-team]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from consensus_mj import load_scenario
from consensus_mj.plants.mujoco import WHEEL_SPEED_LIMIT, DiffDrivePlant
from consensus_mj.sim.pipeline import execute, make_plant, prepare_setup

VARIANTS = [
    {},
    {"handle_offset": 0.04}, {"handle_offset": 0.12}, {"handle_offset": 0.16},
    {"wheel_kv": 0.0033}, {"wheel_kv": 0.01}, {"wheel_kv": 0.015}, {"wheel_kv": 0.025}, {"wheel_kv": 0.03},
    {"wheel_kv": 0.04},
    {"friction": 0.3}, {"friction": 0.6}, {"friction": 1.5},
]


def run(scenario, dobc: bool):
    """(rms after the transient, status, first divergence, max |wheel target| [rad/s], max |torque| [N m])."""
    prepared = prepare_setup(scenario.realize(), plant="mujoco")
    plant = make_plant(prepared.setup, "mujoco")
    peaks = [0.0, 0.0]
    if isinstance(plant, DiffDrivePlant):
        advance = plant.advance

        def measured(u):
            peaks[0] = max(peaks[0], float(np.abs(plant.wheel_targets(u)).max()))
            advance(u)
            peaks[1] = max(peaks[1], float(np.abs(plant.data.actuator_force).max()))

        plant.advance = measured
    result = execute(prepared, dobc=dobc, plant=plant)
    diverged = [e.text for e in result.events if e.kind == "diverged"]
    return result.metrics.tracking.rms_after_transient, result.status, diverged[0] if diverged else "", *peaks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--scenario", default="diffdrive-team")
    args = parser.parse_args()
    base = load_scenario(args.scenario).replace(duration=args.duration)
    p = base.plant
    print(f"{args.scenario}, {args.duration:g} s, window from {base.transient:g} s; "
          f"handle_offset={p.handle_offset:g} m, wheel_kv={p.wheel_kv:g} N m s/rad, friction={p.friction:g}")
    print(f"{'change':<22} {'DOBC rms [m]':>13} {'law (7) rms [m]':>16} {'ratio':>6} {'max w [rad/s]':>14} {'max tau [N m]':>14}  status")
    fmt = lambda v: "-" if v is None or not np.isfinite(v) else f"{v:.5f}"  # noqa: E731
    rows = [("point_mass", base.replace(plant=dataclasses.replace(p, robot="point_mass")))]
    rows += [(", ".join(f"{k}={v:g}" for k, v in c.items()) or "scenario", base.replace(plant=dataclasses.replace(p, **c)))
             for c in VARIANTS]
    for label, scenario in rows:
        (rd, sd, ed, wd, td), (ro, so, eo, wo, to) = run(scenario, True), run(scenario, False)
        ratio = f"{ro / rd:.2f}" if rd and ro and np.isfinite(rd) and np.isfinite(ro) else "-"
        w, tau = (f"{max(wd, wo):.1f}", f"{max(td, to):.3f}") if label != "point_mass" else ("-", "-")
        status = f"dobc {sd} {ed} | open {so} {eo}".strip()
        print(f"{label:<22} {fmt(rd):>13} {fmt(ro):>16} {ratio:>6} {w:>14} {tau:>14}  {status}", flush=True)
    print(f"(caps: wheel speed {WHEEL_SPEED_LIMIT:g} rad/s, torque 0.25 N m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
