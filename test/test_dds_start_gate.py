"""The start gate over real DDS: a recorder that is not the package's sees the whole move.

``dualstage run --no-bag --start-when-subscribed joint_states,reference --wait-for-start``
(lockstep, three processes): nothing moves -- the stage does not even publish step 0 -- until an
external node subscribes to both topics *and* calls ``/trajectory_generator/start``; then the
run goes, the external subscriber receives every sample from step 0 to the end (the same count
as the offline loop), and the ``move_start`` event (transient local, joined late) says t = 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
DOMAIN = 88

pytestmark = pytest.mark.timeout(180)


def test_first_move_waits_for_external_subscribers_and_the_start_signal(tmp_path: Path) -> None:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from dualstage_ros import qos as package_qos
    from dualstage_ros.config import load_sim_config
    from dualstage_ros.conversions import move_start_from_msg
    from dualstage_ros.core.simulate import simulate

    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    proc = subprocess.Popen(
        [str(DUALSTAGE), "run", "--no-bag", "--quiet", "--out", str(tmp_path / "run"),
         "--domain-id", str(DOMAIN), "--timeout", "150",
         "--start-when-subscribed", "joint_states,reference", "--wait-for-start"],
        env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("external_recorder", context=ctx)
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    states: list[int] = []
    events: list[int] = []

    def spin(seconds: float, until: object = None) -> bool:
        import time

        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
            if callable(until) and until():
                return True
            if proc.poll() is not None and until is not None:
                return bool(callable(until) and until())
        return False

    try:
        node.create_subscription(
            Float64MultiArray,
            "move_start",
            lambda m: events.append(move_start_from_msg(m)[0]),
            package_qos.MOVE_START,
        )
        client = node.create_client(Trigger, "/trajectory_generator/start")
        assert spin(60.0, client.service_is_ready), "no /trajectory_generator/start service"
        # the loop is up, the gate closed: no move_start, and in lockstep not even step 0
        spin(2.0)
        assert not events
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE
        )
        node.create_subscription(
            JointState,
            "joint_states",
            lambda m: states.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec),
            qos,
        )
        # subscribed to joint_states only: still held (reference is missing), then also to
        # reference: still held (no start signal)
        spin(1.5)
        assert not states and not events
        node.create_subscription(JointState, "reference", lambda m: None, qos)
        spin(1.5)
        assert not states and not events
        fut = client.call_async(Trigger.Request())
        assert spin(10.0, fut.done)
        assert fut.result().success, fut.result().message
        assert spin(10.0, lambda: bool(events)), "no move_start after the start signal"
        again = client.call_async(Trigger.Request())
        assert spin(10.0, again.done)
        assert not again.result().success  # the gate is open: "already started"
        assert spin(120.0, lambda: proc.poll() is not None), "the run did not finish"
        spin(0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate(timeout=30)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, out + err
    assert events == [0]  # lockstep: the move starts at sim time 0
    n = len(simulate(load_sim_config(ROOT / "config" / "dualstage.yaml")))
    assert min(states) == 0 and len(set(states)) == n, (len(set(states)), n)
