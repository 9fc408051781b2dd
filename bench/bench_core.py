"""Core benchmark (no ROS): per-step costs and offline throughput, with ratios to the targets.

Run:  .venv/bin/python bench/bench_core.py [--json] [--repeat 5]

Measured in one run, on the package configuration (config/dualstage.yaml: 5 kHz, perturbation
set on, velocities measured), best of ``--repeat`` timings each:

1. controller step cost: ``PCSMCController.step`` replayed on the measurements and reference
   samples of a simulated 5 mm move (observer + null motion on) [us/step], target <= 20 us;
   also with position-only measurements (velocity and acceleration estimated);
2. plant step cost: ``DualStagePlant.step`` with friction and disturbances [us/step];
3. reference sample cost: ``ReferenceGenerator.sample`` across the move [us/sample];
4. offline simulation speed: ``simulate`` of a 2 s run (10 001 steps; construction, i.e. the
   stability check, included) [steps/s], target >= 50 000;
5. batch sweep throughput: ``run_sweep`` over B plants [plant-steps/s] for several B (the
   batch loop's wall time, as ``run_sweep`` reports it).

Figures are timed by process CPU time unless ``--clock wall`` (the machine is shared).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.controller import PCSMCController
from dualstage_ros.core.plant import DualStagePlant
from dualstage_ros.core.simulate import simulate
from dualstage_ros.core.spec import replace_flat
from dualstage_ros.core.sweep import SweepConfig, run_sweep
from dualstage_ros.core.trajectory import ReferenceGenerator, RefSample

#: timer of the figures: process CPU time by default (the code's own cost: insensitive to other
#: processes sharing the CPUs); ``--clock wall`` for elapsed time
CLOCK: Callable[[], float] = time.process_time

CONTROLLER_TARGET_US = 20.0
SIM_TARGET_STEPS = 50_000.0


def best(fn: Callable[[], float], repeat: int) -> float:
    """Smallest of ``repeat`` results of ``fn`` (each returns seconds)."""
    return min(fn() for _ in range(repeat))


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=5, help="timings per figure (best is kept)")
    ap.add_argument("--batch", type=int, nargs="*", default=[16, 64, 256, 1024])
    ap.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="time the figures by process CPU time (default) or wall time",
    )
    args = ap.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    cfg = load_sim_config()
    run = simulate(cfg)
    n = len(run)
    refs = [
        RefSample(float(p), float(v), float(a))
        for p, v, a in zip(run.yr, run.vr, run.ar, strict=True)
    ]
    y1 = [float(x) for x in run.y1]
    y2 = [float(x) for x in run.y2]
    v1 = [float(x) for x in run.internal("v1_hat")]  # type: ignore[union-attr]
    v2 = [float(x) for x in run.internal("v2_hat")]  # type: ignore[union-attr]
    fig: dict[str, Any] = {
        "machine": machine(),
        "control_rate_hz": cfg.control_rate_hz,
        "clock": args.clock,
    }

    def ctrl_time(position_only: bool) -> float:
        c = cfg.controller
        if position_only:
            c = replace_flat(c, {"velocity_source": "estimated"})
        ctrl = PCSMCController(cfg.nominal, c, cfg.dt)
        step = ctrl.step
        t0 = CLOCK()
        if position_only:
            for k in range(n):
                step(y1[k], y2[k], None, None, refs[k])
        else:
            for k in range(n):
                step(y1[k], y2[k], v1[k], v2[k], refs[k])
        return CLOCK() - t0

    fig["controller_step_us"] = best(lambda: ctrl_time(False), args.repeat) / n * 1e6
    fig["controller_step_position_only_us"] = best(lambda: ctrl_time(True), args.repeat) / n * 1e6
    u1 = [float(x) for x in run.u[:, 0]]
    u2 = [float(x) for x in run.u[:, 1]]

    def plant_time() -> float:
        plant = DualStagePlant(cfg.plant, cfg.dt)
        step = plant.step
        t0 = CLOCK()
        for k in range(n):
            step(u1[k], u2[k])
        return CLOCK() - t0

    fig["plant_step_us"] = best(plant_time, args.repeat) / n * 1e6
    fig["plant_substeps"] = cfg.plant.substeps
    times = [float(x) for x in run.t]

    def ref_time() -> float:
        ref = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory)
        sample = ref.sample
        t0 = CLOCK()
        for t in times:
            sample(t)
        return CLOCK() - t0

    fig["reference_sample_us"] = best(ref_time, args.repeat) / n * 1e6
    long = dataclasses.replace(cfg, duration_s=2.0)

    def sim_time() -> float:
        t0 = CLOCK()
        simulate(long)
        return CLOCK() - t0

    steps = round(2.0 * cfg.control_rate_hz) + 1
    fig["simulate_steps"] = steps
    fig["simulate_steps_per_s"] = steps / best(sim_time, max(1, args.repeat // 2))
    batch: dict[str, float] = {}
    for size in args.batch:
        res = run_sweep(cfg, SweepConfig(size=size), keep_runs=False)
        batch[str(size)] = res.steps * res.size / res.wall_s
    fig["sweep_plant_steps_per_s"] = batch
    fig["ratio_controller_to_target"] = CONTROLLER_TARGET_US / fig["controller_step_us"]
    fig["ratio_simulate_to_target"] = fig["simulate_steps_per_s"] / SIM_TARGET_STEPS
    if args.json:
        print(json.dumps(fig))
        return 0
    print(f"bench_core on {fig['machine']} ({args.clock} time; sweep loop: wall time)")
    print(
        f"  controller step (measured velocity)   {fig['controller_step_us']:8.2f} us   "
        f"target <= {CONTROLLER_TARGET_US:g} us  (x{fig['ratio_controller_to_target']:.2f} "
        "better than target)"
    )
    print(
        f"  controller step (position only)       {fig['controller_step_position_only_us']:8.2f} us"
    )
    print(
        f"  plant step ({fig['plant_substeps']} substeps, perturbed)   "
        f"{fig['plant_step_us']:8.2f} us"
    )
    print(f"  reference sample                      {fig['reference_sample_us']:8.2f} us")
    print(
        f"  offline simulate ({steps} steps)       {fig['simulate_steps_per_s']:8.0f} steps/s"
        f"  target >= {SIM_TARGET_STEPS:g}  (ratio {fig['ratio_simulate_to_target']:.2f})"
    )
    for size, rate in batch.items():
        print(f"  batch sweep B = {size:>5s}                {rate:10.3g} plant-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
