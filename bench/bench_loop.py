"""Loop benchmark: bare 3-process rclpy loop vs. the real nodes, lockstep and realtime.

Run:  .venv/bin/python bench/bench_loop.py [--seconds 60] [--rates 500 1000 2000] [--only ...]

Measured in one run, over the same DDS (Fast DDS, localhost discovery, an isolated domain):

1. ``bare``: the limit of Python processes here. Three minimal rclpy processes (EventsExecutor,
   contract QoS: reliable, keep last 100) doing exactly the lockstep protocol of docs/DESIGN.md
   without any numerics: the stage publishes ``/clock`` t_k and ``joint_states`` stamped t_k, the
   trajectory process answers ``/clock`` with ``reference`` stamped t_k, the controller pairs state
   and reference by stamp and publishes ``command``; the stage steps k -> k+1 on the command.
   Figure: steps/s.
2. ``lockstep``: ``dualstage run --mode lockstep --no-bag`` (the real nodes as separate
   processes, and ``--compose``), steps/s measured from the run's sample count over the wall time
   between the first and last step (from the stage's log), and its ratio to ``bare``
   (target >= 0.8).
3. ``realtime`` at each rate, separate processes and composed: achieved rate, state->command
   latency p50/p99 and the deadline-miss fraction, as the stage node reports them, CPU per
   process (psutil, percent of one core).

Figures are printed as a table (and ``--json`` as one object). The machine: nproc, CPU model,
kernel are printed with them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dualstage_ros import rosenv  # noqa: E402
from dualstage_ros.launcher import Supervisor  # noqa: E402

PERIOD_NS = 1_000_000  # bare loop: 1 kHz sim time (the value does not change the step rate)


# -- bare loop roles (each runs in its own process) ------------------------------------------


def _qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def set_fifo(priority: int) -> bool:
    """SCHED_FIFO ``priority`` for every thread of this process (0: leave as is)."""
    if priority <= 0:
        return False
    try:
        param = os.sched_param(priority)
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
    except (PermissionError, OSError):
        return False
    return True


def fifo_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (probed in a child, so nothing changes here)."""
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    try:
        return (
            subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=30).returncode
            == 0
        )
    except (OSError, subprocess.SubprocessError):
        return False


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(t_ns, 1_000_000_000)


@contextlib.contextmanager
def _bare_node(name: str, rt: int) -> Iterator[tuple[Any, Any]]:
    """One bare rclpy process: init, a node on an EventsExecutor, SCHED_FIFO ``rt``; Jazzy-style
    shutdown on exit (Ctrl-C and external shutdown end the role quietly)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    rclpy.init()
    node = rclpy.create_node(name)
    ex = EventsExecutor()
    ex.add_node(node)
    set_fifo(rt)
    try:
        yield node, ex
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _spin_while_ok(ex: Any) -> None:
    """Drive the EventsExecutor with spin_once (its spin() busy-loops in these wheels)."""
    import rclpy

    while rclpy.ok():
        ex.spin_once(timeout_sec=0.1)


def role_stage(steps: int, warmup: int, rt: int = 0) -> None:
    """Publish /clock + joint_states at step k, step on the command; print a JSON result."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    with _bare_node("bare_stage", rt) as (node, ex):
        clock_pub = node.create_publisher(Clock, "/clock", _qos())
        js_pub = node.create_publisher(JointState, "joint_states", _qos())
        st: dict[str, Any] = {"k": 0, "last_pub": 0.0, "t_warm": None, "t_end": None}
        js = JointState()
        js.name = ["coarse", "fine"]
        clk = Clock()

        def publish() -> None:
            t_ns = st["k"] * PERIOD_NS
            _set_stamp(clk.clock, t_ns)
            _set_stamp(js.header.stamp, t_ns)
            js.position = [1e-9 * st["k"], 0.0]
            clock_pub.publish(clk)
            js_pub.publish(js)
            st["last_pub"] = time.perf_counter()

        def on_command(msg: Float64MultiArray) -> None:
            st["k"] += 1
            if st["k"] == warmup:
                st["t_warm"] = time.perf_counter()
            if st["k"] >= warmup + steps:
                st["t_end"] = time.perf_counter()
                return
            publish()

        node.create_subscription(Float64MultiArray, "command", on_command, _qos())
        # wait for both peers to be matched, then start; re-publish a lost step 0 (discovery)
        while js_pub.get_subscription_count() < 1 or clock_pub.get_subscription_count() < 1:
            ex.spin_once(timeout_sec=0.05)
        publish()
        while st["t_end"] is None:
            ex.spin_once(timeout_sec=0.1)
            if time.perf_counter() - st["last_pub"] > 0.5 and st["t_end"] is None:
                publish()
        dt = st["t_end"] - st["t_warm"]
        print(json.dumps({"steps": steps, "elapsed_s": dt, "steps_per_s": steps / dt}), flush=True)


def role_trajectory(rt: int = 0) -> None:
    """On /clock t_k publish reference stamped t_k."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    with _bare_node("bare_trajectory", rt) as (node, ex):
        pub = node.create_publisher(JointState, "reference", _qos())
        ref = JointState()
        ref.name = ["endpoint"]

        def on_clock(msg: Clock) -> None:
            ref.header.stamp = msg.clock
            t = _stamp_ns(msg.clock) * 1e-9
            ref.position = [t]
            ref.velocity = [1.0]
            ref.effort = [0.0]
            pub.publish(ref)

        node.create_subscription(Clock, "/clock", on_clock, _qos())
        _spin_while_ok(ex)


def role_controller(rt: int = 0) -> None:
    """Pair joint_states and reference by stamp, publish command [u1, u2]."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    with _bare_node("bare_controller", rt) as (node, ex):
        pub = node.create_publisher(Float64MultiArray, "command", _qos())
        cmd = Float64MultiArray()
        cmd.layout.dim = [MultiArrayDimension(label="u1,u2", size=2, stride=2)]
        states: dict[int, float] = {}
        refs: dict[int, float] = {}

        def answer(stamp: int) -> None:
            e = refs.pop(stamp) - states.pop(stamp)
            cmd.data = [max(-1.0, min(1.0, 100.0 * e)), 0.0]
            pub.publish(cmd)
            for d in (states, refs):  # drop stale entries (lost partners)
                if len(d) > 200:
                    d.clear()

        def on_state(msg: JointState) -> None:
            s = _stamp_ns(msg.header.stamp)
            states[s] = msg.position[0]
            if s in refs:
                answer(s)

        def on_ref(msg: JointState) -> None:
            s = _stamp_ns(msg.header.stamp)
            refs[s] = msg.position[0]
            if s in states:
                answer(s)

        node.create_subscription(JointState, "joint_states", on_state, _qos())
        node.create_subscription(JointState, "reference", on_ref, _qos())
        _spin_while_ok(ex)


# -- measurements -------------------------------------------------------------------------------


def _cpu_seconds(pid: int) -> float:
    import psutil

    try:
        t = psutil.Process(pid).cpu_times()
        return float(t.user + t.system)
    except psutil.Error:
        return float("nan")


def bench_bare(seconds: float, workdir: Path, domain_id: int, rt: int = 0) -> dict[str, Any]:
    """The bare 3-process lockstep loop: steps/s and CPU per process."""
    env = rosenv.ros_environment(domain_id)
    me = [sys.executable, str(Path(__file__).resolve()), "--rt", str(rt), "--role"]
    # calibrate the step count from the expected ~1k steps/s: run ~seconds of steps
    steps = max(500, int(1100 * seconds))
    warmup = 200
    with Supervisor(workdir / f"bare_rt{rt}", env=env, sigint_timeout_s=3.0) as sup:
        sup.start("trajectory", [*me, "trajectory"])
        sup.start("controller", [*me, "controller"])
        stage = sup.start("stage", [*me, "stage", "--steps", str(steps), "--warmup", str(warmup)])
        cpu0 = {c.name: _cpu_seconds(c.pid) for c in sup}
        t0 = time.monotonic()
        rc = stage.wait(seconds * 5 + 60)
        wall = time.monotonic() - t0
        cpu1 = {c.name: _cpu_seconds(c.pid) for c in sup if c.alive()}
        if rc is None or rc != 0:
            raise RuntimeError(f"bare stage failed (rc={rc}):\n{stage.log_tail()}")
    out = json.loads(
        [ln for ln in stage.log_path.read_text().splitlines() if ln.startswith("{")][-1]
    )
    out["cpu_percent"] = {
        n: 100.0 * (cpu1.get(n, float("nan")) - cpu0[n]) / wall
        for n in ("trajectory", "controller")
    }
    return out


# -- real nodes through `dualstage run` ------------------------------------------------------


def _dualstage(*args: str) -> list[str]:
    return [sys.executable, "-m", "dualstage_ros.cli", *args]


def bench_config(workdir: Path, rate_hz: float) -> Path:
    """The package configuration at ``rate_hz`` with gains that are stable there.

    docs/controller.md: at 500 Hz the paper's end-point gains are refused; use
    ``lambda_end = p_end = 250`` and ``q_cutoff_hz = 50``; at 1 kHz the YAML's observer +
    null-motion combination needs ``q_cutoff_hz <= 100``. The bench measures loop timing, so the
    stability check only warns (``on_unstable = warn``) for any other combination.
    """
    import dataclasses

    from dualstage_ros.config import dump_yaml, load_sim_config
    from dualstage_ros.core.spec import replace_flat

    cfg = load_sim_config(None)
    changes: dict[str, Any] = {"on_unstable": "warn"}
    if rate_hz < 1000.0:
        changes.update({"lambda_end": 250.0, "p_end": 250.0, "observer.q_cutoff_hz": 50.0})
    elif rate_hz < 2000.0:
        changes["observer.q_cutoff_hz"] = 100.0
    cfg = dataclasses.replace(
        cfg, control_rate_hz=rate_hz, controller=replace_flat(cfg.controller, changes)
    )
    path = workdir / f"config_{rate_hz:g}.yaml"
    path.write_text(dump_yaml(cfg))
    return path


def bench_run(
    mode: str,
    compose: bool,
    duration_s: float,
    workdir: Path,
    domain_id: int,
    rate_hz: float | None = None,
    rt: int = 0,
) -> dict[str, Any]:
    """One ``dualstage run`` (no bag) of ``duration_s`` sim time; its ``stats.json``."""
    name = f"{mode}{'_composed' if compose else ''}{'' if rate_hz is None else f'_{rate_hz:g}'}"
    name += f"_rt{rt}"
    out_dir = workdir / name
    argv = _dualstage(
        "run",
        "--mode",
        mode,
        "--json",
        "--quiet",
        "--no-bag",
        "--out",
        str(out_dir),
        "--domain-id",
        str(domain_id),
        "--duration",
        f"{duration_s:g}",
    )
    if compose:
        argv.append("--compose")
    if rt > 0:
        argv += ["--rt-priority", str(rt)]
    if rate_hz is not None:
        argv += ["--config", str(bench_config(workdir, rate_hz))]
    proc = subprocess.run(
        argv, capture_output=True, text=True, timeout=duration_s * 20 + 300, cwd=ROOT, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    stats: dict[str, Any] = json.loads((out_dir / "stats.json").read_text())
    return stats


# -- report ---------------------------------------------------------------------------------------


def machine() -> dict[str, str]:
    model = "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    load = ",".join(f"{x:.2f}" for x in os.getloadavg())
    return {
        "nproc": str(os.cpu_count()),
        "cpu": model,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "loadavg": load,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def print_table(results: dict[str, Any]) -> None:
    m = results["machine"]
    print(f"machine: nproc={m['nproc']} cpu='{m['cpu']}' kernel={m['kernel']}")
    print(f"         python={m['python']} load={m['loadavg']} at {m['date']}")
    for block in results["runs"]:
        if len(block) <= 1:  # nothing measured at this setting (e.g. --only bag)
            continue
        rt = block["rt_priority"]
        print(f"\n== scheduling: {'SCHED_FIFO ' + str(rt) if rt else 'normal (SCHED_OTHER)'}")
        bare = block.get("bare")
        if bare:
            cpu = ", ".join(f"{k} {v:.0f}%" for k, v in bare["cpu_percent"].items())
            print(f"bare 3-process loop : {bare['steps_per_s']:.0f} steps/s ({cpu})")
        for key in ("lockstep", "lockstep_composed"):
            r = block.get(key)
            if r:
                cpu = ", ".join(f"{k} {v:.0f}%" for k, v in (r.get("cpu_percent") or {}).items())
                print(
                    f"{key:<20}: {_fmt(r.get('steps_per_s'), '.0f')} steps/s, ratio to bare "
                    f"{_fmt(r.get('ratio_to_bare'), '.2f')} (target >= 0.8; {cpu})"
                )
        rows = block.get("realtime", [])
        if rows:
            hdr = ("rate Hz", "layout", "achieved Hz", "p50 ms", "p99 ms", "miss %", "CPU %")
            print("realtime:")
            print("  " + " | ".join(hdr))
            for r in rows:
                miss = r.get("deadline_miss_fraction")
                cpu = ", ".join(f"{k} {v:.0f}" for k, v in (r.get("cpu_percent") or {}).items())
                cells = [
                    f"{r['rate_hz']:g}",
                    r["layout"],
                    _fmt(r.get("achieved_hz"), ".1f"),
                    _fmt(r.get("latency_p50_ms"), ".3f"),
                    _fmt(r.get("latency_p99_ms"), ".3f"),
                    _fmt(None if miss is None else 100.0 * miss, ".3f"),
                    cpu,
                ]
                print("  " + " | ".join(cells))


def measure(args: argparse.Namespace, work: Path, domain_id: int, rt: int) -> dict[str, Any]:
    """Every loop measurement at one scheduling setting (``rt`` = SCHED_FIFO priority or 0)."""
    block: dict[str, Any] = {"rt_priority": rt}
    if "bare" in args.only:
        block["bare"] = bench_bare(args.seconds, work, domain_id, rt)
    if "lockstep" in args.only:
        from dualstage_ros.config import load_sim_config

        rate = load_sim_config(None).control_rate_hz
        # about `seconds` of wall time at the bare loop's step rate
        sim_s = max(0.2, args.seconds * 1100.0 / rate)
        for compose in (False, True):
            key = "lockstep_composed" if compose else "lockstep"
            st = bench_run("lockstep", compose, sim_s, work, domain_id, rt=rt)
            r: dict[str, Any] = {"steps_per_s": st.get("steps_per_s"), "steps": st.get("steps")}
            if block.get("bare") and r["steps_per_s"]:
                r["ratio_to_bare"] = r["steps_per_s"] / block["bare"]["steps_per_s"]
            r["cpu_percent"] = st.get("cpu_percent")
            block[key] = r
    if "realtime" in args.only:
        rows = []
        for rate in args.rates:
            for compose in (False, True):
                st = bench_run("realtime", compose, args.seconds, work, domain_id, rate, rt)
                rows.append(
                    {
                        "rate_hz": rate,
                        "layout": "composed" if compose else "separate",
                        "achieved_hz": st.get("achieved_hz"),
                        "latency_p50_ms": st.get("latency_p50_ms"),
                        "latency_p99_ms": st.get("latency_p99_ms"),
                        "deadline_miss_fraction": st.get("deadline_miss_fraction"),
                        "cpu_percent": st.get("cpu_percent"),
                    }
                )
        block["realtime"] = rows
    return block


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--role", choices=("stage", "trajectory", "controller"), help=argparse.SUPPRESS)
    p.add_argument("--steps", type=int, default=10000, help=argparse.SUPPRESS)
    p.add_argument("--warmup", type=int, default=200, help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=60.0, help="duration of each measurement")
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0, 2000.0])
    p.add_argument(
        "--only",
        nargs="+",
        choices=("bare", "lockstep", "realtime", "bag"),
        default=["bare", "lockstep", "realtime", "bag"],
    )
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="also measure with SCHED_FIFO at this priority where permitted (0: do not)",
    )
    p.add_argument(
        "--rt-only", action="store_true", help="measure only at --rt-priority (not also normal)"
    )
    p.add_argument("--rt", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--json-out", metavar="FILE", help="also write the results as JSON to FILE")
    args = p.parse_args(argv)

    if args.role == "stage":
        role_stage(args.steps, args.warmup, args.rt)
        return 0
    if args.role == "trajectory":
        role_trajectory(args.rt)
        return 0
    if args.role == "controller":
        role_controller(args.rt)
        return 0

    lease = rosenv.lease_domain_id(args.domain_id)
    # this process too (the recorder benchmark runs in it): nothing needs to be sourced
    rosenv.apply_to_current_process(lease.domain_id)
    results: dict[str, Any] = {"machine": machine(), "seconds": args.seconds, "runs": []}
    priorities = [0] if args.rt_priority <= 0 else [0, args.rt_priority]
    if args.rt_only:
        priorities = [max(0, args.rt_priority)]
    if any(priorities) and not fifo_permitted():
        print("SCHED_FIFO not permitted here: measuring normal scheduling only", file=sys.stderr)
        priorities = [0]
    with tempfile.TemporaryDirectory(prefix="dualstage-bench-") as tmp:
        work = Path(tmp)
        try:
            for rt in priorities:
                results["runs"].append(measure(args, work, lease.domain_id, rt))
            if "bag" in args.only:  # recorder throughput / drops: bench/bench_bag.py
                from bench_bag import run_bench

                results["bag"] = run_bench(
                    min(args.seconds, 10.0), tuple(sorted(set(args.rates))), lease.domain_id
                )
        finally:
            lease.release()
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(results, indent=2) + "\n")
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print_table(results)
        if "bag" in results:
            from bench_bag import format_results

            print("\n" + format_results(results["bag"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
