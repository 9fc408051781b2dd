"""Soak benchmark (not a test): realtime moves at 1 kHz for minutes; memory growth, deadline misses.

Run:  .venv/bin/python bench/bench_soak.py [--minutes 10] [--rate 1000] [--move-period 0.5]
                                           [--config FILE] [--domain-id 78] [--json]

Starts the three nodes as separate processes (realtime mode, the package's YAML) on an isolated
localhost domain, then, from this process, sends ``goal`` alternately ``+target`` and ``0``
every ``--move-period`` seconds (a 5 mm move and back, forever) and listens to ``/diagnostics``.

Measured:

- memory of every node process (RSS, psutil) every ``--sample-s`` seconds; the growth is the
  RSS at the end against the RSS after the warm-up (``--warmup-s``, default 10 % of the run,
  at least 10 s), in percent (target < 5 %), plus the least-squares slope after the warm-up
  [MiB/min];
- CPU of every node process (percent of one core over the run after the warm-up);
- deadline misses, ticks and the miss fraction as the stage and the controller report them on
  ``/diagnostics`` (cumulative counters, last report), watchdog trips, refused inputs, the worst
  window latency p99;
- the number of moves commanded;
- **safety trips** (issue 9: a normal run is never tripped): every latch the stage and the
  controller report on ``safe_stop`` (travel, speed, following error, loop health), with the time
  into the soak and the reason. ``--config FILE`` runs a configuration of the package (e.g.
  ``config/realtime_500hz.yaml``, its rate and gains) instead of the package YAML at ``--rate``.

Every child is stopped at the end (also on Ctrl-C or an error): the supervisor's
SIGINT/SIGTERM/SIGKILL ladder, PDEATHSIG if this process dies.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import psutil  # noqa: E402

from dualstage_ros import rosenv  # noqa: E402
from dualstage_ros.launcher import Supervisor, python_module_argv  # noqa: E402

CONFIG = ROOT / "config" / "dualstage.yaml"
NODES = ("stage_simulator", "pcsmc_controller", "trajectory_generator")


def node_argv(
    node: str, rate: float | None, work: Path, rt_priority: int = 0, config: Path | None = None
) -> list[str]:
    """Command line of one node in realtime mode at ``rate`` Hz: the package YAML (or
    ``config``, at its own rate when ``rate`` is None) plus an override YAML under the node's
    name (``-p`` would lose against the YAML's node section)."""
    import yaml

    mode = "loop_mode" if node == "pcsmc_controller" else "mode"
    values: dict[str, Any] = {mode: "realtime", "rt_priority": rt_priority}
    if rate is not None:
        values["control_rate_hz"] = float(rate)
    if node == "stage_simulator":
        values.update({"duration_s": 0.0, "autostart": True})
    if node == "trajectory_generator":
        values.update({"targets_m": [0.0]})
    if node == "pcsmc_controller" and config is None:  # the package's null motion is tuned for
        values.update({"null_motion": {"kp": 3500.0, "kd": 23.0}})  # 5 kHz: the core's (1 kHz)
    override = work / f"{node}.soak.yaml"
    override.write_text(yaml.safe_dump({node: {"ros__parameters": values}}))
    base = CONFIG if config is None else config
    args = ["--ros-args", "--params-file", str(base), "--params-file", str(override)]
    return python_module_argv(f"dualstage_ros.nodes.{node}", *args)


def _slope_per_min(ts: list[float], ys: list[float]) -> float:
    n = len(ts)
    if n < 2:
        return math.nan
    mt = sum(ts) / n
    my = sum(ys) / n
    den = sum((t - mt) ** 2 for t in ts)
    return (
        60.0 * sum((t - mt) * (y - my) for t, y in zip(ts, ys, strict=True)) / den if den else 0.0
    )


def soak(args: argparse.Namespace) -> dict[str, Any]:
    lease = rosenv.lease_domain_id(args.domain_id)
    env = rosenv.ros_environment(lease.domain_id)
    rosenv.apply_to_current_process(lease.domain_id)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    from dualstage_ros import qos as ds_qos
    from dualstage_ros.conversions import safe_stop_from_msg
    from dualstage_ros.diagnostics import status_values

    duration = args.minutes * 60.0
    warmup = args.warmup_s if args.warmup_s is not None else max(10.0, 0.1 * duration)
    log_dir = Path(tempfile.mkdtemp(prefix="dualstage-soak-"))
    diag: dict[str, dict[str, str]] = {}
    worst_p99: dict[str, float] = {}
    mem: dict[str, list[tuple[float, int]]] = {n: [] for n in NODES}
    cpu0: dict[str, float] = {}
    moves = 0
    result: dict[str, Any] = {}
    trips: list[dict[str, Any]] = []
    config = Path(args.config).resolve() if args.config else None
    # the rate given to the nodes (None: the config's own) and the rate the soak runs at
    rate = args.rate if args.rate is not None else (None if config is not None else 1000.0)
    if rate is None:
        import yaml

        params = yaml.safe_load(config.read_text())["/**"]["ros__parameters"]  # type: ignore[union-attr]
        rate_run = float(params["control_rate_hz"])
    else:
        rate_run = float(rate)
    with Supervisor(log_dir, env=env) as sup:
        for node in NODES:
            sup.start(node, node_argv(node, rate, log_dir, args.rt_priority, config))
        procs = {n: psutil.Process(sup[n].pid) for n in NODES}
        rclpy.init(domain_id=lease.domain_id)
        probe = rclpy.create_node("soak_probe")
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
        )

        def on_diag(msg: DiagnosticArray) -> None:
            for st in msg.status:
                vals = status_values(st)
                name = st.name.lstrip("/").split(":")[0]
                diag[name] = vals | {"_level": str(st.level[0]), "_message": st.message}
                if "latency_p99_ms" in vals:
                    p99 = float(vals["latency_p99_ms"])
                    worst_p99[name] = max(worst_p99.get(name, 0.0), p99)

        probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos)

        def on_safe_stop(msg: DiagnosticStatus) -> None:
            source, reason = safe_stop_from_msg(msg)
            if reason:
                trips.append({"t_s": time.monotonic() - t_start, "node": source, "reason": reason})
                if not args.json:
                    print(f"[soak] TRIP {source}: {reason}", flush=True)

        probe.create_subscription(DiagnosticStatus, "safe_stop", on_safe_stop, ds_qos.SAFE_STOP)
        goal_pub = probe.create_publisher(Float64, "goal", 10)
        ex = EventsExecutor()
        ex.add_node(probe)
        t_start = time.monotonic()
        next_move = t_start + args.start_delay_s
        next_sample = t_start
        next_print = t_start + 30.0
        target = args.target
        try:
            while True:
                now = time.monotonic()
                el = now - t_start
                if el >= duration + args.start_delay_s:
                    break
                sup.check()
                if now >= next_move:
                    goal_pub.publish(Float64(data=target if moves % 2 == 0 else 0.0))
                    moves += 1
                    next_move += args.move_period
                if now >= next_sample:
                    for n, p in procs.items():
                        mem[n].append((el, p.memory_info().rss))
                        if el >= warmup and n not in cpu0:
                            ct = p.cpu_times()
                            cpu0[n] = ct.user + ct.system
                            cpu0[n + "@t"] = el
                    next_sample += args.sample_s
                if not args.json and now >= next_print:
                    st = diag.get("stage_simulator", {})
                    print(
                        f"[soak] {el:6.0f} s  moves {moves}  stage ticks {st.get('ticks', '?')}"
                        f"  misses {st.get('deadline_misses', '?')}",
                        flush=True,
                    )
                    next_print += 30.0
                ex.spin_once(timeout_sec=0.005)
            el_end = time.monotonic() - t_start
            for n, p in procs.items():
                mem[n].append((el_end, p.memory_info().rss))
                ct = p.cpu_times()
                t0 = cpu0.get(n + "@t", 0.0)
                used = ct.user + ct.system - cpu0.get(n, 0.0)
                result.setdefault("cpu_percent", {})[n] = 100.0 * used / max(1e-9, el_end - t0)
            # let one more diagnostics round arrive
            t_diag = time.monotonic() + 1.5
            while time.monotonic() < t_diag:
                ex.spin_once(timeout_sec=0.05)
        finally:
            ex.shutdown()
            probe.destroy_node()
            rclpy.try_shutdown()
        codes = sup.stop_all()
    lease.release()
    memory: dict[str, Any] = {}
    for n, samples in mem.items():
        after = [(t, r) for t, r in samples if t >= warmup] or samples[-1:]
        ref = after[0][1]
        end = samples[-1][1]
        memory[n] = {
            "rss_start_mib": samples[0][1] / 2**20,
            "rss_after_warmup_mib": ref / 2**20,
            "rss_end_mib": end / 2**20,
            "growth_percent": 100.0 * (end - ref) / ref,
            "slope_mib_per_min": _slope_per_min(
                [t for t, _ in after], [r / 2**20 for _, r in after]
            ),
        }
    loops: dict[str, Any] = {}
    for n in NODES:
        d = diag.get(n, {})
        keep = (
            "ticks",
            "deadline_misses",
            "deadline_miss_fraction",
            "watchdog_trips",
            "loop_rate_hz",
            "dropped_samples",
            "estop",
            "travel_trips",
            "loop_health_trips",
            "following_error_trips",
        )
        loops[n] = {k: d[k] for k in keep if k in d}
        loops[n].update({k: v for k, v in d.items() if k.startswith("refused.")})
        if n in worst_p99:
            loops[n]["worst_window_latency_p99_ms"] = worst_p99[n]
        if d:
            loops[n]["level"] = d["_level"]
            loops[n]["message"] = d["_message"]
    result.update(
        {
            "machine": {
                "nproc": os.cpu_count(),
                "cpu": platform.processor() or platform.machine(),
                "kernel": platform.release(),
                "load_avg_1m_at_end": os.getloadavg()[0],
            },
            "minutes": args.minutes,
            "rt_priority": args.rt_priority,
            "rate_hz": rate_run,
            "config": str(config) if config is not None else "package",
            "safety_trips": trips,
            "warmup_s": warmup,
            "moves": moves,
            "memory": memory,
            "loops": loops,
            "exit_codes": codes,
            "logs": str(log_dir),
        }
    )
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="soak length [min] (default 10)")
    p.add_argument(
        "--rate", type=float, default=None, help="control rate [Hz] (1000; --config: its own)"
    )
    p.add_argument("--config", default=None, help="params file instead of the package YAML")
    p.add_argument("--move-period", type=float, default=0.5, help="s between goals (default 0.5)")
    p.add_argument("--target", type=float, default=0.005, help="move length [m] (default 5 mm)")
    p.add_argument("--sample-s", type=float, default=5.0, help="memory sampling period [s]")
    p.add_argument("--warmup-s", type=float, default=None, help="memory reference time [s]")
    p.add_argument("--start-delay-s", type=float, default=3.0, help="discovery time [s]")
    p.add_argument("--domain-id", type=int, default=78, help="ROS domain (default 78)")
    p.add_argument(
        "--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the nodes (0 = off)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    res = soak(args)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    m = res["machine"]
    print(
        f"soak: {res['minutes']} min realtime at {res['rate_hz']:g} Hz, {res['moves']} moves,"
        f" rt_priority {res['rt_priority']};"
        f" {m['nproc']} CPUs, {m['cpu']}, kernel {m['kernel']}, load {m['load_avg_1m_at_end']:.2f}"
    )
    print(
        f"{'process':<22}{'RSS warm MiB':>13}{'RSS end MiB':>12}{'growth %':>10}"
        f"{'MiB/min':>9}{'CPU %':>7}"
    )
    for n, r in res["memory"].items():
        print(
            f"{n:<22}{r['rss_after_warmup_mib']:>13.1f}{r['rss_end_mib']:>12.1f}"
            f"{r['growth_percent']:>10.2f}{r['slope_mib_per_min']:>9.3f}"
            f"{res['cpu_percent'].get(n, math.nan):>7.1f}"
        )
    trips = res["safety_trips"]
    print(f"safety trips: {len(trips)} ({res['config']})")
    for tr in trips:
        print(f"  {tr['t_s']:8.1f} s  {tr['node']}: {tr['reason']}")
    for n, lp in res["loops"].items():
        print(f"{n}: " + ", ".join(f"{k}={v}" for k, v in lp.items()))
    ok = all(r["growth_percent"] < 5.0 for r in res["memory"].values())
    print(f"memory growth < 5 % in every process: {'yes' if ok else 'NO'}")
    print(f"logs: {res['logs']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
