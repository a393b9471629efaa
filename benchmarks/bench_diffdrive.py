"""Per-physics-step cost of the differential-drive plant (advance: handle map, wind wrench, mj_step) against bare mj_step of the same model, N = 4 and 100.

Not yet folded into bench_loop.py, whose imports predate the package layers
(consensus_mj.analysis, .loop, .recording no longer exist). Usage:
PYTHONPATH=. python benchmarks/bench_diffdrive.py
"""
import time, numpy as np, mujoco, dataclasses
from consensus_mj import load_scenario
from consensus_mj.plants.diff_drive_scenarios import diff_drive_scenario
from consensus_mj.plants.mujoco import MujocoPlant
for name, n in (("paper-case2-dobc", 4), ("swarm-100", 100)):
    base = load_scenario(name).replace(duration=2.0)
    s = diff_drive_scenario(base)
    setup = s.realize(); p = MujocoPlant(setup); p.reset(setup.initial_positions, s.xi0)
    u = np.tile([0.2, 0.1], (n, 1)); K = 200
    t0 = time.perf_counter()
    for _ in range(K): p.advance(u)
    plant_t = time.perf_counter() - t0
    d = mujoco.MjData(p.model); mujoco.mj_forward(p.model, d)
    t0 = time.perf_counter()
    for _ in range(K * p.substeps): mujoco.mj_step(p.model, d)
    bare = time.perf_counter() - t0
    print(n, f"plant advance {1e6*plant_t/(K*p.substeps):.1f} us/step, bare {1e6*bare/(K*p.substeps):.1f} us/step, ratio {plant_t/bare:.2f}")
