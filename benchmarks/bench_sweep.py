"""Monte-Carlo sweeps against MuJoCo's stepping floor: the whole ``consensus-mj sweep`` command, measured.

On ``paper-case2-dobc`` (MuJoCo, 4 robots, 60 s: 30 000 physics steps a run)
it measures, in child processes so that every figure includes what a user
waits for:

1. **preparation**: the driver's side of a sweep (``check_plan`` and the
   batches cut from it, nothing run) for 256 seeds and for a 10 000-point
   plan (``--set controller.gamma`` x seeds), in a fresh process, with the
   peak of traced memory (``tracemalloc``);
2. **floor**: bare ``mj_step`` of one packed model holding as many agents as
   the 256 runs (256 teams, 1024 bodies) for a run's 30 000 physics steps,
   divided by the workers; also with a constant ``xfrc_applied`` on every
   robot (MuJoCo's own cost of the wind's field);
3. **sweep**: ``consensus-mj sweep paper-case2-dobc --seeds 1-256 --workers W``
   for W = 1, 2, ``--repeats`` times interleaved (median and spread);
4. **sequential**: ``consensus_mj.simulate`` of the 256 seeds, one after the
   other in one process (the calls only; ``--sequential`` fewer seeds in a
   quick run, flagged as extrapolated);
5. **scaling**: the sweep for 1 to 10 000 runs with 1 and 2 workers; the
   10 000-run sweep runs under a pseudo-terminal (the progress bar is drawn)
   into a resumable directory, which ``--resume`` then finds complete;
6. a plot of wall time against runs for both worker counts and the floor
   (``--plot``).

Usage::

    python benchmarks/bench_sweep.py                     # ~25 min: every figure of benchmarks/README.md
    python benchmarks/bench_sweep.py --quick             # ~3 min: sizes up to 256, one repeat
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import platform
import pty
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import termios
import textwrap
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO = "paper-case2-dobc"
SEEDS = 256
SIZES = (1, 4, 16, 64, 256, 1024, 10_000)
QUICK_SIZES = (1, 16, 64, 256)
PARTS = ("preparation", "floor", "sweep_256", "sequential", "scaling")
TARGETS = {"sweep_2w_over_floor": 1.5, "speedup_over_sequential": 8.0, "prepare_256_s": 0.5, "prepare_10000_s": 5.0,
           "sweep_10000_s": 300.0}


def _python(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON object last.

    (In a scratch working directory: ``python -c`` puts the working directory first on ``sys.path``, where another
    checkout of the package would shadow the installed one.)
    """
    with tempfile.TemporaryDirectory() as scratch:
        done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], check=True, capture_output=True, text=True,
                              cwd=scratch)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _cli() -> list[str]:
    script = Path(sys.executable).with_name("consensus-mj")
    return [str(script)] if script.exists() else [sys.executable, "-m", "consensus_mj"]


# ------------------------------------------------------------- preparation --

PREPARE = """
    import json, time, tracemalloc
    from consensus_mj import load_scenario
    from consensus_mj.sim.sweep import check_plan, plan_batches
    from consensus_mj.spec.points import plan_points
    scenario = load_scenario("{scenario}")
    plan = plan_points("{seeds}", {sets!r})

    def prepare():
        started = time.perf_counter()
        checked = check_plan(scenario, plan)
        batches = sum(1 for _ in plan_batches(scenario, checked, workers=2))
        return time.perf_counter() - started, batches, len(checked.structures)

    seconds, batches, structures = prepare()  # cold: the first certificate of each distinct loop is computed here
    tracemalloc.start()  # a second pass, traced (tracing slows it down: the time above is untraced)
    prepare()
    peak = tracemalloc.get_traced_memory()[1]
    print(json.dumps({{"points": len(plan), "prepare_s": seconds, "batches": batches, "structures": structures,
                      "peak_traced_MiB": peak / 2**20}}))
"""
# (label, seeds, --set): 256 seeds; 10 000 seeds; 10 gains x 1000 seeds (10 distinct loops, 10 certificates).
PLANS = (("256 seeds", "1-256", []), ("10000 seeds", "1-10000", []),
         ("10 gammas x 1000 seeds", "1-1000", ["controller.gamma=" + ",".join(f"{1.0 + 0.1 * i:.1f}" for i in range(10))]))


def preparation() -> dict:
    """The driver's side of three plans, each in a fresh process (cold memos), then traced in a second pass."""
    out = {}
    for label, seeds, sets in PLANS:
        out[label] = _python(PREPARE.format(seeds=seeds, sets=sets, scenario=SCENARIO))
        print(f"preparation of {label}: {out[label]['prepare_s']:.3f} s ({out[label]['batches']} batches, "
              f"peak traced memory {out[label]['peak_traced_MiB']:.2f} MiB)", flush=True)
    return out


# ------------------------------------------------------------------- floor --

FLOOR = """
    import json, time, mujoco, numpy as np
    from consensus_mj import load_scenario
    from consensus_mj.sim.pipeline import make_plant, prepare
    base = load_scenario("{scenario}")
    runs = [prepare(base.with_seed(seed)) for seed in range(1, {teams} + 1)]
    plant = make_plant(runs)  # one packed model of every team (built as a sweep builds a batch)
    steps = base.n_control_steps() * base.physics_substeps
    out = {{"teams": {teams}, "bodies": int(plant.n_agents), "steps": steps}}
    for label, xfrc in (("bare_s", False), ("bare_xfrc_s", True)):
        data = mujoco.MjData(plant.model)
        if xfrc:
            data.xfrc_applied[plant.body_ids, :2] = 1.0
        started = time.perf_counter()
        mujoco.mj_step(plant.model, data, nstep=steps)
        out[label] = time.perf_counter() - started
    print(json.dumps(out))
"""


def floor() -> dict:
    out = _python(FLOOR.format(scenario=SCENARIO, teams=SEEDS))
    print(f"floor: bare mj_step of {out['bodies']} bodies x {out['steps']} steps {out['bare_s']:.2f} s "
          f"(with xfrc {out['bare_xfrc_s']:.2f} s)", flush=True)
    return out


# ------------------------------------------------------------------- sweeps --


def _drain(fd: int, tail: list[str]) -> None:
    """Read a pseudo-terminal until it closes, keeping the last screen line (the bar's last state)."""
    buffer = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:
            break
        if not chunk:
            break
        buffer = (buffer + chunk)[-4096:]
    text = buffer.decode(errors="replace").replace("\r", "\n")
    lines = [line.strip() for line in text.splitlines() if "|" in line]  # the bar's states
    tail.extend(lines[-1:])


def sweep(runs: int, workers: int, out: Path, *, terminal: bool = False, resume: bool = False) -> dict:
    """Wall time of the whole command (interpreter start-up included); with ``terminal`` under a pseudo-terminal."""
    command = _cli() + ["sweep", SCENARIO, "--seeds", f"1-{runs}", "--workers", str(workers), "--out", str(out)]
    command += ["--resume"] if resume else ["--force"]
    tail: list[str] = []
    load = os.getloadavg()[0]  # other work on the machine when this started (the 1-minute average)
    started = time.perf_counter()
    if terminal:
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a terminal's size: tqdm draws to it
        reader = threading.Thread(target=_drain, args=(master, tail), daemon=True)
        reader.start()
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=slave, text=True, cwd=out.parent)
        os.close(slave)
        reader.join(5.0)
        os.close(master)
    else:
        done = subprocess.run(command, capture_output=True, text=True, cwd=out.parent)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}: {done.stdout}{getattr(done, 'stderr', '')}")
    with open(out / "runs.csv") as handle:
        rows = sum(1 for _ in handle) - 1
    result = {"runs": runs, "workers": workers, "wall_s": wall, "rows": rows, "load_1min_before": load,
              "stdout": done.stdout.strip().splitlines()}
    if terminal:
        result["terminal_tail"] = tail
    return result


def repeated_sweeps(repeats: int, work: Path) -> dict:
    """The 256-seed sweep with 1 and 2 workers, interleaved ``repeats`` times."""
    walls: dict[int, list[float]] = {1: [], 2: []}
    loads: dict[int, list[float]] = {1: [], 2: []}
    for r in range(repeats):
        for workers in (2, 1):
            result = sweep(SEEDS, workers, work / f"sweep{workers}")
            assert result["rows"] == SEEDS, result
            walls[workers].append(result["wall_s"])
            loads[workers].append(result["load_1min_before"])
            print(f"  repeat {r + 1}: {SEEDS} seeds, {workers} worker(s): {result['wall_s']:.2f} s "
                  f"(load {result['load_1min_before']:.2f})", flush=True)
    return {str(w): {"walls_s": v, "median_s": statistics.median(v), "min_s": min(v), "max_s": max(v),
                     "load_1min_before": loads[w]} for w, v in walls.items()}


SEQUENTIAL = """
    import json, time
    import consensus_mj
    consensus_mj.simulate("{scenario}", seed=1)  # warm: the first certificate, the eigenvalues
    started = time.perf_counter()
    for seed in range(1, {count} + 1):
        assert consensus_mj.simulate("{scenario}", seed=seed).status == "ok"
    print(json.dumps({{"count": {count}, "wall_s": time.perf_counter() - started}}))
"""


def sequential(count: int) -> dict:
    out = _python(SEQUENTIAL.format(scenario=SCENARIO, count=count))
    out["per_run_s"] = out["wall_s"] / count
    out["extrapolated_to_256"] = count != SEEDS
    out["for_256_s"] = out["per_run_s"] * SEEDS
    print(f"sequential: {count} simulate calls {out['wall_s']:.1f} s ({out['per_run_s']:.3f} s each)", flush=True)
    return out


def scaling(sizes: tuple[int, ...], work: Path, known: dict, worker_counts: tuple[int, ...] = (2, 1)) -> dict:
    """Wall time of the sweep for each size and worker count (256 from the repeats); 10 000 under a terminal."""
    table: dict[str, dict[str, float]] = {"1": {}, "2": {}}
    extra = {}
    for runs in sizes:
        for workers in worker_counts:
            if runs == SEEDS and str(workers) in known:  # the median of the repeats
                table[str(workers)][str(runs)] = known[str(workers)]["median_s"]
                continue
            big = runs >= 10_000
            result = sweep(runs, workers, work / f"scale{workers}", terminal=big)
            assert result["rows"] == runs, result
            table[str(workers)][str(runs)] = result["wall_s"]
            print(f"  {runs} runs, {workers} worker(s): {result['wall_s']:.1f} s (load {result['load_1min_before']:.2f})",
                  flush=True)
            if big and workers == 2:
                again = sweep(runs, workers, work / f"scale{workers}", resume=True)
                extra = {"sweep_10000": result, "resume_of_complete_s": again["wall_s"], "resume_stdout": again["stdout"]}
    return {"walls_s": table, **extra}


# -------------------------------------------------------------------- plot --


def plot(path: Path, table: dict, per_run_floor: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=120)
    for workers, style in (("1", "o-"), ("2", "s-")):
        sizes = sorted(int(k) for k in table[workers])
        ax.plot(sizes, [table[workers][str(n)] for n in sizes], style, label=f"consensus-mj sweep, {workers} worker(s)")
    every = sorted({int(k) for w in table.values() for k in w})
    for workers, style in ((1, ":"), (2, "--")):
        ax.plot(every, [n * per_run_floor / workers for n in every], style, color="grey",
                label=f"floor: bare mj_step / {workers} worker(s)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"runs of {SCENARIO} (60 s, 4 robots, MuJoCo)")
    ax.set_ylabel("wall time of the whole command [s]")
    ax.set_title("Sweep wall time against the number of runs")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path}", flush=True)


# --------------------------------------------------------------------- main --


def targets(out: dict) -> dict:
    floor_2w = out["floor"]["bare_s"] / 2
    sweep_2w = out["sweep_256"]["2"]["median_s"]
    found = {
        "prepare_256_s": out["preparation"]["256 seeds"]["prepare_s"],
        "prepare_10000_s": max(out["preparation"][k]["prepare_s"] for k in ("10000 seeds", "10 gammas x 1000 seeds")),
        "sweep_2w_over_floor": sweep_2w / floor_2w,
        "sweep_2w_over_floor_with_xfrc": sweep_2w / (out["floor"]["bare_xfrc_s"] / 2),
        "speedup_over_sequential": out["sequential"]["for_256_s"] / sweep_2w,
        "sweep_10000_s": out["scaling"].get("sweep_10000", {}).get("wall_s"),
    }
    met = {}
    for key, limit in TARGETS.items():
        value = found[key]
        met[key] = None if value is None else (value >= limit if key == "speedup_over_sequential" else value <= limit)
    return {"figures": found, "limits": TARGETS, "met": met}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the 256-seed sweeps (interleaved)")
    parser.add_argument("--sequential", type=int, default=SEEDS, help="seeds run one by one (fewer: extrapolated)")
    parser.add_argument("--quick", action="store_true", help="one repeat, 32 sequential seeds, sizes up to 256")
    parser.add_argument("--json", type=Path, default=HERE / "results_sweep.json")
    parser.add_argument("--plot", type=Path, default=HERE / "sweep_scaling.png")
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                        help="measure only these (the others are kept from --json when it exists)")
    parser.add_argument("--sizes", type=int, nargs="+", help="the scaling part's numbers of runs")
    parser.add_argument("--scaling-workers", type=int, nargs="+", choices=(1, 2), default=[2, 1],
                        help="the scaling part's worker counts")
    args = parser.parse_args()
    repeats, count, sizes = (1, 32, QUICK_SIZES) if args.quick else (args.repeats, args.sequential, SIZES)
    sizes = tuple(args.sizes) if args.sizes else sizes
    import mujoco

    out: dict = json.loads(args.json.read_text()) if set(args.parts) != set(PARTS) and args.json.exists() else {}
    out.update({"scenario": SCENARIO, "machine": f"{platform.machine()}, {os.cpu_count()} cpus, python "
                f"{platform.python_version()}, mujoco {mujoco.__version__}"})
    out.setdefault("dates", {})
    work = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    measure = {"preparation": preparation, "floor": floor, "sweep_256": lambda: repeated_sweeps(repeats, work),
               "sequential": lambda: sequential(count),
               "scaling": lambda: scaling(sizes, work, out.get("sweep_256", {}), tuple(args.scaling_workers))}
    try:
        for part in PARTS:
            if part in args.parts:
                started = os.getloadavg()[0]
                found = measure[part]()
                if part == "scaling" and "scaling" in out:  # new sizes replace old ones, the rest is kept
                    for workers, walls in found.pop("walls_s").items():
                        out["scaling"]["walls_s"].setdefault(workers, {}).update(walls)
                    out["scaling"].update(found)
                else:
                    out[part] = found
                out["dates"][part] = {"date": time.strftime("%Y-%m-%d %H:%M"), "load_1min_before": started,
                                      "load_1min_after": os.getloadavg()[0]}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out["targets"] = targets(out)
    plot(args.plot, out["scaling"]["walls_s"], out["floor"]["bare_s"] / SEEDS)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["targets"], indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
