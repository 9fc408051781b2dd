"""Multi-process node tests over real DDS (each process its own session, killed at the end).

- lockstep: the three node processes reproduce ``core.simulate.simulate`` for the same
  configuration to <= 1e-9 m in every sample (state, reference) and every command;
- composed (one process, one executor): the same;
- bad parameters: refused at start-up (non-zero exit naming the parameter and its range).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from dds_harness import CONFIG, Collector, node_cmd, processes

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.simulate import simulate

pytestmark = pytest.mark.dds

DURATION_S = 0.06  # the 5 mm move (~47 ms at alpha 0.9) and a short tail


def _reference_run(duration_s: float = DURATION_S, **changes: object):  # type: ignore[no-untyped-def]
    cfg = load_sim_config(CONFIG)
    cfg = dataclasses.replace(cfg, duration_s=duration_s, **changes)
    return cfg, simulate(cfg)


def _check_equal(col: Collector, run, period_ns: int) -> None:  # type: ignore[no-untyped-def]
    n = len(run.t)
    stamps = [k * period_ns for k in range(n)]
    missing = [s for s in stamps if s not in col.states or s not in col.commands]
    assert not missing, f"{len(missing)} of {n} samples not seen, first {missing[:3]}"
    y1 = np.array([col.states[s][0] for s in stamps])
    y2 = np.array([col.states[s][1] for s in stamps])
    u = np.array([col.commands[s] for s in stamps])
    assert np.max(np.abs(y1 - run.y1)) <= 1e-9
    assert np.max(np.abs(y2 - run.y2)) <= 1e-9
    assert np.max(np.abs(u - run.u)) <= 1e-9
    refs = [s for s in stamps if s in col.refs]
    assert len(refs) >= n - 1
    yr = np.array([col.refs[s][0] for s in refs])
    idx = [s // period_ns for s in refs]
    assert np.max(np.abs(yr - run.yr[idx])) <= 1e-9
    # the move really happened (not a trivially equal standstill)
    assert abs(y1[-1] + y2[-1] - 0.005) < 1e-4
    assert abs(y1[0] + y2[0] - run.yr[0]) < 1e-12  # started at rest at the reference


STAGE_LOCKSTEP = {"duration_s": DURATION_S, "exit_when_done": True, "wait_for_recorder": True}


def test_lockstep_three_processes_equal_offline_simulation(tmp_path: Path) -> None:
    cfg, run = _reference_run()
    col = Collector(61)
    try:
        with processes(61, tmp_path) as procs:
            procs.start("trajectory_generator", node_cmd("trajectory_generator", {}))
            procs.start("pcsmc_controller", node_cmd("pcsmc_controller", {}))
            assert col.wait_matched(("reference", "command"))
            stage = procs.start("stage_simulator", node_cmd("stage_simulator", STAGE_LOCKSTEP))
            ok = col.spin_until(lambda: stage.poll() is not None, 60.0)
            assert ok, procs.log("stage_simulator")
            assert stage.returncode == 0, procs.log("stage_simulator")
            col.spin_until(lambda: len(col.commands) >= len(run.t), 2.0)
            log = procs.log("stage_simulator")
        _check_equal(col, run, cfg.period_ns)
        assert "run done (lockstep" in log
    finally:
        col.close()


#: variants of the composed run: the package YAML; position-only measurement (empty velocity in
#: joint_states: the controller estimates it); the stage elsewhere than the trajectory's
#: configured start, the trajectory started from the measured end point (the same numbers as
#: simulate() with plant and reference both starting there)
COMPOSED_VARIANTS = {
    "yaml": "",
    "position_only": "stage_simulator:\n  ros__parameters:\n    encoder:\n      velocity: false\n",
    "start_from_measured": (
        "stage_simulator:\n  ros__parameters:\n    y1_initial_m: 0.001\n"
        "trajectory_generator:\n  ros__parameters:\n    start_from_measured: true\n"
    ),
    # the stage's delay model (issue 8): lockstep applies the answer to sample k from k + 1,
    # as simulate() with the same delay.periods predicts it
    "delay": "stage_simulator:\n  ros__parameters:\n    delay:\n      periods: 1\n",
}


@pytest.mark.parametrize("variant", list(COMPOSED_VARIANTS))
def test_composed_lockstep_equals_offline_simulation(tmp_path: Path, variant: str) -> None:
    from dualstage_ros.core.spec import replace_flat

    cfg = load_sim_config(CONFIG)
    if variant == "position_only":
        cfg = dataclasses.replace(cfg, plant=replace_flat(cfg.plant, {"encoder.velocity": False}))
    elif variant == "start_from_measured":
        traj = dataclasses.replace(cfg.trajectory, start_position_m=0.001)
        plant = replace_flat(cfg.plant, {"y1_initial_m": 0.001})
        cfg = dataclasses.replace(cfg, trajectory=traj, plant=plant)
    elif variant == "delay":
        from dualstage_ros.core.timing import DelayConfig

        cfg = dataclasses.replace(cfg, delay=DelayConfig(periods=1))
    cfg = dataclasses.replace(cfg, duration_s=DURATION_S)
    run = simulate(cfg)
    extra = tmp_path / "variant.yaml"
    extra.write_text(COMPOSED_VARIANTS[variant] or "{}\n")
    col = Collector(62)
    try:
        with processes(62, tmp_path) as procs:
            cmd = [*node_cmd("composed", STAGE_LOCKSTEP), "--params-file", str(extra)]
            p = procs.start("composed", cmd)
            assert col.spin_until(lambda: p.poll() is not None, 60.0), procs.log("composed")
            assert p.returncode == 0, procs.log("composed")
        _check_equal(col, run, cfg.period_ns)
    finally:
        col.close()


@pytest.mark.parametrize(
    ("module", "param", "value", "expect"),
    [
        ("pcsmc_controller", "lambda_end", "-5.0", "lambda_end = -5.0: expected a finite value in"),
        ("trajectory_generator", "alpha", "1.5", "alpha = 1.5: expected a finite value in (0, 1]"),
        ("stage_simulator", "fine_stroke_m", "0.0", "fine_stroke_m = 0.0: expected"),
        ("stage_simulator", "mode", "fast", "mode = 'fast': expected one of 'lockstep'"),
    ],
)
def test_bad_parameter_refused_at_startup(
    tmp_path: Path, module: str, param: str, value: str, expect: str
) -> None:
    # a node-specific YAML entry wins over "-p" (a /** override): give the bad value per node
    extra = tmp_path / "bad.yaml"
    extra.write_text(f"{module}:\n  ros__parameters:\n    {param}: {value}\n")
    with processes(63, tmp_path) as procs:
        cmd = node_cmd(module, {})
        cmd += ["--params-file", str(extra)]
        p = procs.start(module, cmd)
        rc = p.wait(timeout=30)
        log = procs.log(module)
    assert rc != 0, log
    assert expect in log, log


RT_YAML = """\
/**:
  ros__parameters:
    control_rate_hz: 500.0
pcsmc_controller:
  ros__parameters:
    lambda_end: 100.0
    p_end: 100.0
    lambda_coarse: 50.0
    p_coarse: 50.0
    observer:
      q_cutoff_hz: 30.0
    null_motion:
      kp: 3500.0
      kd: 23.0
"""
#: realtime at 500 Hz vs the lockstep run of the same configuration (documented in docs/nodes.md):
#: the end point within RT_EXACT_TOL_M of the lockstep end point at the same time since the first
#: sample when the run had no deadline miss and no overrun (it is then the lockstep loop), else
#: within RT_TRACK_TOL_M + RT_PER_MISS_M per missed or overrun period (a period with the previous
#: input held moves the end point by up to ~0.3 mm during the saturated phases of the move); and
#: within RT_FINAL_TOL_M of the target at the end.
RT_EXACT_TOL_M = 5e-5
RT_TRACK_TOL_M = 1e-3
RT_PER_MISS_M = 1e-4
RT_FINAL_TOL_M = 2e-5


def test_realtime_500hz_completes_move_within_tolerance_of_lockstep(tmp_path: Path) -> None:
    extra = tmp_path / "rt.yaml"
    extra.write_text(RT_YAML)
    ctrl_over = {"lambda_end": 100.0, "p_end": 100.0, "lambda_coarse": 50.0, "p_coarse": 50.0}
    ctrl_over |= {"null_motion.kp": 3500.0, "null_motion.kd": 23.0}  # package's: for 5 kHz
    cfg = load_sim_config(CONFIG)
    from dualstage_ros.core.spec import replace_flat

    controller = replace_flat(cfg.controller, {**ctrl_over, "observer.q_cutoff_hz": 30.0})
    cfg = dataclasses.replace(cfg, control_rate_hz=500.0, controller=controller, duration_s=0.3)
    run = simulate(cfg)
    col = Collector(64)

    def cmd(module: str, params: dict[str, object]) -> list[str]:
        return [*node_cmd(module, params), "--params-file", str(extra)]

    try:
        with processes(64, tmp_path) as procs:
            # rt_priority: SCHED_FIFO where permitted, so that the loop holds 500 Hz on a busy
            # machine (a warning and normal scheduling where not permitted)
            rt = {"mode": "realtime", "rt_priority": 20}
            procs.start("trajectory_generator", cmd("trajectory_generator", rt))
            procs.start(
                "pcsmc_controller",
                cmd("pcsmc_controller", {"loop_mode": "realtime", "rt_priority": 20}),
            )
            # give the controller and trajectory time to be discovered (realtime does not wait)
            assert col.spin_until(lambda: col.node.count_publishers("reference") >= 1, 20.0)
            assert col.spin_until(lambda: col.node.count_subscribers("joint_states") >= 2, 20.0)
            col.spin_until(lambda: False, 1.0)
            stage = procs.start(
                "stage_simulator",
                cmd(
                    "stage_simulator",
                    {
                        **rt,
                        "duration_s": 0.3,
                        "exit_when_done": True,
                        "wait_for_recorder": True,
                    },
                ),
            )
            ok = col.spin_until(lambda: stage.poll() is not None, 60.0)
            assert ok and stage.returncode == 0, procs.log("stage_simulator")
            log = procs.log("stage_simulator")
    finally:
        col.close()
    stamps = sorted(col.states)
    assert len(stamps) >= 140, log
    t0 = stamps[0]
    t = np.array([(s - t0) * 1e-9 for s in stamps])
    y = np.array([col.states[s][0] + col.states[s][1] for s in stamps])
    y_ls = np.interp(t, run.t, run.y1 + run.y2)
    dev = float(np.max(np.abs(y - y_ls)))
    # tracking error against the reference the trajectory node published for that time
    from dualstage_ros.core.trajectory import ReferenceGenerator

    gen = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory)
    e_rt = y - np.array([gen.sample(float(x)).position for x in t])
    e_ls = run.y1 + run.y2 - run.yr
    t_dev = t[np.argmax(np.abs(y - y_ls))]
    print(
        f"realtime 500 Hz: max |y_rt - y_lockstep| = {dev:.3e} m at t = {t_dev:.4f}, "
        f"max |e_rt| = {np.max(np.abs(e_rt)):.3e}, max |e_ls| = {np.max(np.abs(e_ls)):.3e}, "
        f"final error {abs(y[-1] - 0.005):.3e} m; {log.splitlines()[-1][-220:]}"
    )
    stats = dict(re.findall(r"(\w+) ([-\d.e+]+)(?:,|$)", log.splitlines()[-1].split("):", 1)[1]))
    late = float(stats["deadline_misses"]) + float(stats["overruns"])
    tol = RT_EXACT_TOL_M if late == 0 else RT_TRACK_TOL_M + RT_PER_MISS_M * late
    if dev > tol:  # keep the data of a failed run for inspection
        import json

        dump = {str(k): [*col.states[k][:2], *col.commands.get(k, ())] for k in stamps}
        (tmp_path / "realtime_states.json").write_text(json.dumps(dump))
    assert dev <= tol, f"deviation {dev:.3e} m > {tol:.3e} m; {stats}; data in {tmp_path}"
    assert float(stats["ticks"]) + float(stats["overruns"]) >= 145  # 151 periods in 0.3 s
    assert abs(y[-1] - 0.005) <= RT_FINAL_TOL_M, f"final error {y[-1] - 0.005:.3e} m; {stats}"
    answered = sum(1 for s in stamps if s in col.commands)
    assert answered >= 0.9 * len(stamps)
    assert "deadline_misses" in log and "latency_p50_ms" in log


def test_goal_replans_mid_move(tmp_path: Path) -> None:
    """A goal published mid-move (lockstep, paced) re-plans: the end point goes to the new
    target."""
    col = Collector(65)
    stage_params = {
        "duration_s": 0.25,
        "exit_when_done": True,
        "wait_for_recorder": True,
        "real_time_factor": 0.1,  # the 45 ms move takes ~0.45 s wall: time to re-plan mid-move
    }
    try:
        with processes(65, tmp_path) as procs:
            procs.start("trajectory_generator", node_cmd("trajectory_generator", {}))
            procs.start("pcsmc_controller", node_cmd("pcsmc_controller", {}))
            assert col.wait_matched(("reference", "command"))
            assert col.spin_until(lambda: col.goal_pub.get_subscription_count() >= 1, 30.0)
            stage = procs.start("stage_simulator", node_cmd("stage_simulator", stage_params))
            # mid-move: after 10 ms of sim time (the 5 mm move takes ~45 ms)
            assert col.spin_until(lambda: max(col.states, default=0) >= 10_000_000, 30.0)
            col.publish_goal(0.002)
            col.publish_goal(float("nan"))  # refused and logged, the plan is unchanged
            ok = col.spin_until(lambda: stage.poll() is not None, 60.0)
            assert ok and stage.returncode == 0, procs.log("stage_simulator")
            col.spin_until(lambda: False, 0.5)
            tlog = procs.log("trajectory_generator")
            # later sets over DDS: refused with the parameter and its range, or applied
            r = col.set_remote_parameter("/pcsmc_controller", "lambda_end", 0.0)
            assert not r.successful
            assert "lambda_end = 0.0: expected a finite value in (0, 100000] [rad/s]" in r.reason
            r = col.set_remote_parameter("/trajectory_generator", "alpha", 0.8)
            assert r.successful, r.reason
    finally:
        col.close()
    stamps = sorted(col.refs)
    yr = [col.refs[s][0] for s in stamps]
    assert max(yr) < 0.005 - 1e-4, "the reference still went to the first target"
    assert abs(yr[-1] - 0.002) < 1e-12
    end = max(col.states)
    assert abs(col.states[end][0] + col.states[end][1] - 0.002) < 2e-5
    assert "goal 0.002 m" in tlog and "accepted" in tlog
    assert "goal refused" in tlog and "nan" in tlog
