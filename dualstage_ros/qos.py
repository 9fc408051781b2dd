"""Explicit QoS profile of every stream of the topic contract (docs/DESIGN.md, docs/nodes.md).

All control streams are reliable, keep-last, volatile: in lockstep a lost sample would stall the
loop until the stage's re-publish timeout, and the depth (100) absorbs bursts without blocking
the writer. ``goal`` and ``/diagnostics`` are low-rate (depth 10). ``/clock`` is reliable so that
every lockstep tick reaches the trajectory node.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "CLOCK",
    "COMMAND",
    "CONTROLLER_STATE",
    "DIAGNOSTICS",
    "GOAL",
    "JOINT_STATES",
    "REFERENCE",
    "control_stream",
]


def control_stream(depth: int = 100) -> QoSProfile:
    """Reliable, keep last ``depth``, volatile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


JOINT_STATES = control_stream(100)
REFERENCE = control_stream(100)
COMMAND = control_stream(100)
CONTROLLER_STATE = control_stream(100)
CLOCK = control_stream(100)
GOAL = control_stream(10)
DIAGNOSTICS = control_stream(10)
