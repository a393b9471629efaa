"""Seconds per run: sequential single runs against the packed sweep with 1 and 2 workers.

Side by side in one process, on paper-case2-dobc (MuJoCo, 60 s per run):

* sequential: ``execute`` of each point in turn (no recording), on the
  first ``--sequential`` seeds (per-run cost, extrapolated to all seeds);
* sweep, 1 worker: every seed, packed, in this process;
* sweep, 2 workers: every seed, packed, two worker processes;
* floor: bare ``mj_step`` on one packed model of a batch, for as many
  physics steps as the batch's run;
* a cProfile of one packed batch (top functions by own time).

Usage::

    python benchmarks/bench_sweep.py [--seeds 256] [--sequential 16] [--json FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import time

import mujoco

from consensus_mj import load_scenario
from consensus_mj.sim import sweep as sw
from consensus_mj.spec.points import plan_points


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="paper-case2-dobc")
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--sequential", type=int, default=16, help="seeds run one at a time (extrapolated)")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    base = load_scenario(args.scenario)
    points = sw.make_points(base, plan_points(f"1-{args.seeds}", []))
    plant = base.plant.kind
    out: dict = {"scenario": args.scenario, "plant": plant, "seeds": args.seeds, "cpus": os.cpu_count(),
                 "python": platform.python_version(), "mujoco": mujoco.__version__, "load": os.getloadavg()}

    started = time.perf_counter()
    for p in points[: args.sequential]:
        sw._single(p.scenario, plant, dobc=True, should_stop=None)
    seq = (time.perf_counter() - started) / args.sequential
    out["sequential_s_per_run"] = seq

    for workers in (1, 2):
        started = time.perf_counter()
        rows, _ = sw.sweep_rows(points, workers=workers)
        wall = time.perf_counter() - started
        assert len(rows) == len(points) and all(r["status"] == "ok" for r in rows.values())
        out[f"sweep_{workers}w_s_per_run"] = wall / len(points)
        out[f"speedup_{workers}w"] = seq / (wall / len(points))

    batch = sw.make_batches(points, plant, workers=1)[0]
    setups = [p.scenario.realize() for p in batch]
    packed = sw._pack_setup(setups)
    from consensus_mj.plants.mujoco import MujocoPlant

    model = MujocoPlant(packed).model
    data = mujoco.MjData(model)
    steps = base.n_control_steps() * round(base.control_period / base.plant.timestep)
    started = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    floor = (time.perf_counter() - started) / len(batch)
    out["batch_teams"] = len(batch)
    out["floor_mj_step_s_per_run"] = floor

    profile = cProfile.Profile()
    profile.enable()
    started = time.perf_counter()
    sw.execute_packed([p.scenario for p in batch], plant)
    out["packed_batch_s_per_run"] = (time.perf_counter() - started) / len(batch)
    profile.disable()
    text = io.StringIO()
    pstats.Stats(profile, stream=text).sort_stats("tottime").print_stats(8)
    out["profile_top"] = text.getvalue().splitlines()[-14:]
    out["extrapolated_10000_runs_2w_min"] = 10_000 * out["sweep_2w_s_per_run"] / 60
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(out, handle, indent=2)


if __name__ == "__main__":
    main()
