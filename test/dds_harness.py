"""Helpers of the multi-process node tests: start nodes in their own sessions, collect topics.

Every process is started with ``start_new_session=True`` and stopped by :meth:`Procs.close`
(SIGINT to its process group, then SIGKILL), also when the test fails. The collector is an rclpy
node in the test process on its own context and domain.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "dualstage.yaml"


def node_cmd(module: str, params: dict[str, Any], config: Path | None = CONFIG) -> list[str]:
    cmd = [sys.executable, "-m", f"dualstage_ros.nodes.{module}", "--ros-args"]
    if config is not None:
        cmd += ["--params-file", str(config)]
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        cmd += ["-p", f"{k}:={v}"]
    return cmd


def env_for(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class Procs:
    """Child processes of one test, each in its own session, logs in ``log_dir``."""

    domain: int
    log_dir: Path
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(
            cmd,
            env=env_for(self.domain),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def wait(self, name: str, timeout: float) -> int:
        return self.procs[name].wait(timeout=timeout)

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5.0)
        for p in self.procs.values():  # nothing of the group may survive
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)


@contextlib.contextmanager
def processes(domain: int, log_dir: Path) -> Iterator[Procs]:
    procs = Procs(domain, log_dir)
    try:
        yield procs
    finally:
        procs.close()


class Collector:
    """rclpy node on its own context: records joint_states, reference, command by stamp."""

    def __init__(self, domain: int, namespace: str = "") -> None:
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, Float64MultiArray

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("test_collector", namespace=namespace, context=self.ctx)
        from rclpy.experimental import EventsExecutor

        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE
        )
        self.states: dict[int, tuple[float, float, tuple[float, ...]]] = {}
        self.state_order: list[int] = []
        self.velocities: dict[int, tuple[float, ...]] = {}
        self.refs: dict[int, tuple[float, float, float]] = {}
        self.commands: dict[int, tuple[float, float]] = {}
        self.subs = {
            "joint_states": self.node.create_subscription(
                JointState, "joint_states", self._on_state, qos
            ),
            "reference": self.node.create_subscription(JointState, "reference", self._on_ref, qos),
            "command": self.node.create_subscription(
                Float64MultiArray, "command", self._on_cmd, qos
            ),
        }
        self.goal_pub = self.node.create_publisher(Float64, "goal", 10)

    def _on_state(self, msg: Any) -> None:
        s = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if s not in self.states:
            self.state_order.append(s)
        self.states[s] = (msg.position[0], msg.position[1], tuple(msg.effort))
        self.velocities[s] = tuple(msg.velocity)

    def _on_ref(self, msg: Any) -> None:
        s = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.refs[s] = (msg.position[0], msg.velocity[0], msg.effort[0])

    def _on_cmd(self, msg: Any) -> None:
        from dualstage_ros.conversions import command_stamp_ns

        s = command_stamp_ns(msg)
        if s is not None:
            self.commands[s] = (msg.data[0], msg.data[1])

    def wait_matched(self, topics: tuple[str, ...], timeout: float = 30.0) -> bool:
        """Spin until each subscription of ``topics`` has a matched publisher."""
        return self.spin_until(
            lambda: all(self.subs[t].get_publisher_count() >= 1 for t in topics), timeout
        )

    def set_remote_parameter(self, node: str, name: str, value: object) -> Any:
        """``set_parameters`` on another process's node; returns its SetParametersResult."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node)
        assert client.wait_for_services(timeout_sec=10.0), f"no parameter services of {node}"
        fut = client.set_parameters([Parameter(name, value=value)])
        assert self.spin_until(fut.done, 10.0), f"set_parameters on {node} timed out"
        return fut.result().results[0]

    def publish_goal(self, target: float) -> None:
        from std_msgs.msg import Float64

        self.goal_pub.publish(Float64(data=float(target)))

    def spin_until(self, cond: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            if cond():
                # drain what is still queued
                for _ in range(200):
                    self.executor.spin_once(timeout_sec=0.0)
                return True
        return False

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
