"""Synthetic contract publisher for bag tests and benchmarks.

Run as ``python -m dualstage_ros.bag.synthetic``.

Publishes, at ``--rate`` Hz for ``--count`` steps, the contract topics with deterministic content:
step ``k`` (sample time ``t_k = k * period_ns``) gives

- ``/clock`` = ``t_k`` (with ``--clock``),
- ``joint_states``: stamp ``t_k``, name [coarse, fine], position [``k*1e-6``, ``-k*1e-9``],
  velocity [], effort [``u1``, ``u2``] with ``u1 = sin(k/100)``, ``u2 = cos(k/100)``,
- ``reference``: stamp ``t_k``, name [endpoint], position [``k*1e-6``], velocity [``1e-3``],
  effort [``0.5``],
- ``command``: data [``u1``, ``u2``], layout label "u1,u2",
- ``controller_state`` (with ``--state``): data [k, 2k, 3k], label "a,b,c".

It first waits (up to ``--wait-s``) until every publisher has ``--subscribers`` matched
subscriptions, so a recorder started before it misses nothing; the steps are paced on the wall
clock (absolute deadlines, no drift). At the end it prints one JSON line
``{"published": {topic: count}, "rate_hz": ..., "elapsed_s": ...}``. Use
:func:`expected_joint_state` etc. to check recorded payloads.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

__all__ = ["expected_command", "expected_joint_state", "expected_reference", "main"]


def expected_joint_state(k: int) -> tuple[list[float], list[float]]:
    """(position, effort) of ``joint_states`` step k."""
    return [k * 1e-6, -k * 1e-9], [math.sin(k / 100.0), math.cos(k / 100.0)]


def expected_reference(k: int) -> tuple[float, float, float]:
    """(position, velocity, acceleration) of ``reference`` step k."""
    return k * 1e-6, 1e-3, 0.5


def expected_command(k: int) -> list[float]:
    """``command`` data of step k."""
    return [math.sin(k / 100.0), math.cos(k / 100.0)]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dualstage_ros.bag.synthetic", description=__doc__)
    ap.add_argument("--rate", type=float, default=1000.0, help="steps per second [Hz]")
    ap.add_argument("--count", type=int, default=1000, help="number of steps")
    ap.add_argument("--clock", action="store_true", help="also publish /clock")
    ap.add_argument("--state", action="store_true", help="also publish controller_state")
    ap.add_argument("--subscribers", type=int, default=1, help="matched subscriptions to wait for")
    ap.add_argument("--wait-s", type=float, default=20.0, help="longest wait for subscribers [s]")
    ap.add_argument("--linger-s", type=float, default=1.0, help="stay alive after the last step")
    ap.add_argument(
        "--depth", type=int, default=1000, help="keep-last depth of the reliable publishers"
    )
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from ..qos import control_stream

    rclpy.init(args=[])
    node = rclpy.create_node("synthetic_publisher")
    try:
        qos = control_stream(args.depth)
        pubs: dict[str, Any] = {
            "joint_states": node.create_publisher(JointState, "joint_states", qos),
            "reference": node.create_publisher(JointState, "reference", qos),
            "command": node.create_publisher(Float64MultiArray, "command", qos),
        }
        if args.state:
            pubs["controller_state"] = node.create_publisher(
                Float64MultiArray, "controller_state", qos
            )
        if args.clock:
            pubs["/clock"] = node.create_publisher(Clock, "/clock", qos)
        executor: Any = EventsExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + args.wait_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() >= args.subscribers for p in pubs.values()):
                break
            executor.spin_once(timeout_sec=0.02)
        else:
            print(json.dumps({"error": "subscribers not matched"}), flush=True)
            return 3
        time.sleep(0.2)  # let the reliable readers finish matching on their side

        period_ns = round(1e9 / args.rate)
        js = JointState()
        js.name = ["coarse", "fine"]
        ref = JointState()
        ref.name = ["endpoint"]
        cmd = Float64MultiArray()
        cmd.layout.dim = [MultiArrayDimension(label="u1,u2", size=2, stride=2)]
        st = Float64MultiArray()
        st.layout.dim = [MultiArrayDimension(label="a,b,c", size=3, stride=3)]
        clk = Clock()
        counts = dict.fromkeys(pubs, 0)
        t0 = time.monotonic_ns()
        for k in range(args.count):
            target = t0 + k * period_ns
            while True:
                rem = target - time.monotonic_ns()
                if rem <= 0:
                    break
                time.sleep(rem * 1e-9 if rem > 300_000 else 0)
            t_k = k * period_ns
            sec, nsec = divmod(t_k, 1_000_000_000)
            if args.clock:
                clk.clock.sec, clk.clock.nanosec = sec, nsec
                pubs["/clock"].publish(clk)
                counts["/clock"] += 1
            pos, eff = expected_joint_state(k)
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            js.position = pos
            js.effort = eff
            pubs["joint_states"].publish(js)
            rp, rv, ra = expected_reference(k)
            ref.header.stamp.sec, ref.header.stamp.nanosec = sec, nsec
            ref.position, ref.velocity, ref.effort = [rp], [rv], [ra]
            pubs["reference"].publish(ref)
            cmd.data = expected_command(k)
            pubs["command"].publish(cmd)
            counts["joint_states"] += 1
            counts["reference"] += 1
            counts["command"] += 1
            if args.state:
                st.data = [float(k), 2.0 * k, 3.0 * k]
                pubs["controller_state"].publish(st)
                counts["controller_state"] += 1
        elapsed = (time.monotonic_ns() - t0) * 1e-9
        end = time.monotonic() + args.linger_s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        print(
            json.dumps({"published": counts, "rate_hz": args.rate, "elapsed_s": elapsed}),
            flush=True,
        )
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
