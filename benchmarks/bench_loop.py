"""Closed loop against bare MuJoCo stepping, for N = 4, 100 and 1000 robots (and 4, 50 wheeled robots).

For each team size the team model is built once; then, in the same process
and interleaved, it times (a) a bare loop of ``mj_step`` on that compiled
model for the same number of physics steps and (b) the full closed-loop run
(controller, observer, wind, arrays and metrics: ``run_loop``) followed by
writing the ``.rrd`` recording. Medians over the repeats are reported.

It also runs a 60 s, 1000-robot ``consensus-mj run swarm-1000`` in a child
process and reads its peak resident memory, and splits the recording of a
4-robot run into its fixed cost and a cost per simulated second.

Usage::

    python benchmarks/bench_loop.py [--repeats 5] [--json benchmarks/results.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from consensus_mj.io.recording import write_recording
from consensus_mj.sim.pipeline import execute, make_plant, prepare

# (team size, bundled scenario, simulated seconds per repeat)
# The differential-drive cases come last (the slope below reads cases 1 and 2);
# their bare floor is mj_step of the same wheeled team model (free joints,
# wheel hinges, tyre contacts). Their wind is always xfrc_applied (a force at
# the handle point needs its torque), so the qfrc column repeats the run.
CASES = [(4, "paper-case2-dobc", 60.0), (100, "swarm-100", 20.0), (1000, "swarm-1000", 6.0),
         (4, "diffdrive-team", 60.0), (50, "diffdrive-swarm", 12.0)]
TARGET_RATIO = {"paper-case2-dobc": 2.0, "swarm-100": 1.3, "swarm-1000": 1.3, "diffdrive-team": 2.0, "diffdrive-swarm": 1.3}


def bare_steps(model: mujoco.MjModel, steps: int, *, wind_bodies: int = 0) -> float:
    """Seconds for ``steps`` calls of mj_step on a fresh MjData.

    ``wind_bodies > 0`` sets a constant nonzero ``xfrc_applied`` on bodies
    1..wind_bodies first: MuJoCo's own cost of external forces, the floor of
    any loop that applies a wind through ``xfrc_applied``.
    """
    data = mujoco.MjData(model)
    data.xfrc_applied[1 : wind_bodies + 1, :2] = 1.0
    started = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return time.perf_counter() - started


def full_run(prepared, out: Path) -> tuple[float, float, int]:
    """(loop seconds, recording seconds, physics steps) of one closed-loop run through the pipeline."""
    plant = make_plant(prepared)  # builds and compiles the team (not timed)
    result = execute(prepared, plant=plant)
    if result.status != "ok":
        raise RuntimeError(f"benchmark run ended {result.status}: {result.events[-1].text}")
    out.mkdir(parents=True)
    started = time.perf_counter()
    write_recording(out / "recording.rrd", prepared, [("", "DOBC", result, prepared.certificate)])
    return result.metrics.wall_time_s, time.perf_counter() - started, result.metrics.physics_steps


def recording_fixed_cost(repeats: int) -> dict:
    """The recording's fixed cost for 4 robots: the intercept of recording time against run length (1, 10, 60 s).

    The recording of a paper-case2-dobc run is timed (median of ``repeats``,
    after one untimed warm-up) for three run lengths; a least-squares line
    through the three medians splits it into a per-second part and the
    fixed part (blueprint, static entities, stream set-up, the file's write).
    """
    lengths, medians = [1.0, 10.0, 60.0], []
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in lengths:
            prepared = prepare("paper-case2-dobc", duration=seconds)
            result = execute(prepared)
            runs = [("", "DOBC", result, prepared.certificate)]
            write_recording(Path(tmp) / "warm.rrd", prepared, runs)
            times = []
            for r in range(repeats):
                started = time.perf_counter()
                write_recording(Path(tmp) / f"r{r}.rrd", prepared, runs)
                times.append(time.perf_counter() - started)
            medians.append(statistics.median(times))
    slope, intercept = np.polyfit(lengths, medians, 1)
    return {"run_s": lengths, "recording_median_s": medians, "fixed_s": float(intercept), "per_run_second_s": float(slope)}


def hold_paths(repeats: int, holds: int = 2000) -> list[dict]:
    """CPU microseconds per hold (``advance`` with zero commands) of each of the plant's bit-identical hold paths.

    ``loop`` steps the substeps from Python, ``rollout`` hands each hold to
    ``mujoco.rollout`` (Python once per hold), ``auto`` is the default (one
    ``mj_step(nstep=S)`` when the forcing is steady, else the loop). On the
    paper case (wind on), the same case without wind, and a packed batch of
    64 paper teams (a sweep's model); best of ``repeats``.
    """
    from consensus_mj import load_scenario
    from consensus_mj.plants.mujoco import MujocoPlant

    base = load_scenario("paper-case2-dobc").with_values({"duration": 2.0, "transient": 1.0})
    cases = [("paper-case2-dobc, 4 robots", [prepare(base)]),
             ("no wind, 4 robots", [prepare(base.with_values({"disturbance.enabled": False, "observer.enabled": False}))]),
             ("64 packed teams, 256 robots", [prepare(base.with_seed(seed)) for seed in range(1, 65)])]
    rows = []
    for label, batch in cases:
        plant = make_plant(batch)
        u = np.zeros(plant.batch_shape)
        count = max(20, holds // len(batch))
        best: dict[str, float] = {}
        for _ in range(repeats):
            for path in ("loop", "rollout", "auto"):
                MujocoPlant.hold_path = path
                plant.reset()
                started = time.process_time()  # CPU time: single-threaded work, steadier than wall time on a shared machine
                for _ in range(count):
                    plant.advance(u)
                best[path] = min(best.get(path, np.inf), (time.process_time() - started) / count)
        MujocoPlant.hold_path = "auto"
        rows.append({"case": label, "substeps": plant.substeps, "steady": bool(plant._steady),
                     **{f"{k}_us_per_hold": 1e6 * v for k, v in best.items()}})
    return rows


def peak_memory_of_a_60s_1000_robot_run() -> float:
    """Peak RSS [GiB] of ``consensus-mj run swarm-1000`` (60 s, recording on) in a child."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "consensus_mj", "run", "swarm-1000", "--out", str(Path(tmp) / "run")],
            check=True, capture_output=True,
        )
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # KiB -> GiB


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=Path(__file__).with_name("results.json"))
    parser.add_argument("--quick", action="store_true", help="2 repeats, shorter runs, no memory run")
    parser.add_argument("--cases", nargs="+", metavar="SCENARIO", help="only these bundled scenarios of CASES")
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats

    rows = []
    for n, name, seconds in CASES:
        if args.cases and name not in args.cases:
            continue
        prepared = prepare(name, duration=seconds / (4 if args.quick else 1))
        scenario = prepared.scenario
        qfrc = prepare(scenario.with_values({"plant.wind": "qfrc_applied"}))
        model = make_plant(prepared).model  # built once; every run compiles the same MJCF
        bare, bare_wind, loop, record, loop_q, steps = [], [], [], [], [], 0
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(repeats):
                loop_s, record_s, steps = full_run(prepared, Path(tmp) / f"r{r}")
                bare.append(bare_steps(model, steps))
                bare_wind.append(bare_steps(model, steps, wind_bodies=n))
                loop_q.append(full_run(qfrc, Path(tmp) / f"q{r}")[0])
                loop.append(loop_s)
                record.append(record_s)
        b, lo, rec = statistics.median(bare), statistics.median(loop), statistics.median(record)
        bw, lq = statistics.median(bare_wind), statistics.median(loop_q)
        rows.append(
            {
                "agents": n,
                "scenario": name,
                "simulated_s": scenario.duration,
                "physics_steps": steps,
                "bare_us_per_step": 1e6 * b / steps,
                "full_us_per_step": 1e6 * (lo + rec) / steps,
                "loop_us_per_step": 1e6 * lo / steps,
                "ratio_full_bare": (lo + rec) / b,
                "ratio_loop_bare": lo / b,
                "bare_with_xfrc_us_per_step": 1e6 * bw / steps,
                "ratio_loop_bare_with_xfrc": lo / bw,
                "qfrc_full_us_per_step": 1e6 * (lq + rec) / steps,
                "ratio_full_bare_qfrc": (lq + rec) / b,
                "real_time_factor": scenario.duration / (lo + rec),
                "recording_s": rec,
                "recording_share_of_loop": rec / lo,
                "target_ratio": TARGET_RATIO[name],
            }
        )
        print(f"N={n:5d} {name}: bare {rows[-1]['bare_us_per_step']:8.1f} us/step, full {rows[-1]['full_us_per_step']:8.1f} us/step", flush=True)

    by_name = {r["scenario"]: r for r in rows}
    slope = (float(np.log(by_name["swarm-1000"]["full_us_per_step"] / by_name["swarm-100"]["full_us_per_step"]) / np.log(10.0))
             if "swarm-100" in by_name and "swarm-1000" in by_name else float("nan"))
    memory = None if args.quick or args.cases else peak_memory_of_a_60s_1000_robot_run()
    fixed = recording_fixed_cost(repeats)
    holds = hold_paths(repeats)
    summary = {
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}, mujoco {mujoco.__version__}",
        "repeats": repeats,
        "cases": rows,
        "loglog_slope_100_to_1000": slope,
        "peak_memory_gib_60s_1000_robots": memory,
        "recording_fixed_cost_4_robots": fixed,
        "hold_paths": holds,
        "targets": {
            "ratio": all(r["ratio_full_bare"] <= r["target_ratio"] for r in rows),
            "slope<=1.1": None if np.isnan(slope) else slope <= 1.1,
            "recording<=10%": all(r["recording_share_of_loop"] <= 0.10 for r in rows),
            "memory<4GiB": None if memory is None else memory < 4.0,
            "recording_fixed<0.04s": fixed["fixed_s"] < 0.04,
            "swarm-1000 loop<=1.2x(bare+xfrc)": (by_name["swarm-1000"]["ratio_loop_bare_with_xfrc"] <= 1.2
                                                 if "swarm-1000" in by_name else None),
        },
    }

    print()
    print(f"{'N':>5} {'scenario':<17} {'bare us/step':>13} {'full us/step':>13} {'ratio':>6} {'target':>7} {'loop only':>10} {'RTF':>7} {'record s':>9} {'record/loop':>12}")
    for r in rows:
        print(
            f"{r['agents']:>5} {r['scenario']:<17} {r['bare_us_per_step']:>13.1f} {r['full_us_per_step']:>13.1f} {r['ratio_full_bare']:>6.2f} "
            f"{'<= ' + format(r['target_ratio'], '.1f'):>7} {r['ratio_loop_bare']:>10.2f} {r['real_time_factor']:>7.1f} "
            f"{r['recording_s']:>9.3f} {100 * r['recording_share_of_loop']:>11.1f}%"
        )
    print()
    print("where the time goes (us per physics step):")
    print(f"{'N':>5} {'bare':>8} {'bare+xfrc':>10} {'loop':>8} {'loop/(bare+xfrc)':>17} {'full, wind as qfrc':>19} {'ratio':>6}")
    for r in rows:
        print(
            f"{r['agents']:>5} {r['bare_us_per_step']:>8.1f} {r['bare_with_xfrc_us_per_step']:>10.1f} {r['loop_us_per_step']:>8.1f} "
            f"{r['ratio_loop_bare_with_xfrc']:>17.2f} {r['qfrc_full_us_per_step']:>19.1f} {r['ratio_full_bare_qfrc']:>6.2f}"
        )
    print(f"time per physics step, N = 100 -> 1000: log-log slope {slope:.3f} (target <= 1.1)")
    if memory is not None:
        print(f"peak memory of a 60 s run of 1000 robots (recording on): {memory:.2f} GiB (target < 4 GiB)")
    print("hold paths (CPU us per hold, best of the repeats; the same bits on every path):")
    for h in holds:
        print(f"  {h['case']:<28} S={h['substeps']} {'steady' if h['steady'] else 'varying'} forcing: loop "
              f"{h['loop_us_per_hold']:.1f}, rollout {h['rollout_us_per_hold']:.1f}, auto {h['auto_us_per_hold']:.1f}")
    print(f"recording of 4 robots: fixed {fixed['fixed_s']:.4f} s + {fixed['per_run_second_s'] * 1e3:.2f} ms per simulated s "
          f"(medians {', '.join(f'{m:.3f}' for m in fixed['recording_median_s'])} s for runs of 1, 10, 60 s; target < 0.04 s)")
    print("targets: " + ", ".join(f"{k} {'met' if v else ('-' if v is None else 'MISSED')}" for k, v in summary["targets"].items()))
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
