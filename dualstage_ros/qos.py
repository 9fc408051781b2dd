"""Explicit QoS profile of every stream of the topic contract (docs/DESIGN.md, docs/nodes.md).

All control streams are reliable, keep-last, volatile: in lockstep a lost sample would stall the
loop until the stage's re-publish timeout, and the depth absorbs bursts without blocking the
writer. The depth (2000) is the writer's history: a reliable keep-last writer drops a sample that
a slow reader (the bag recorder under load) has not acknowledged once ``depth`` newer samples
exist, so the depth bounds how far the recorder may lag (2000 samples = 0.4 s at 5 kHz lockstep,
1 s at 2 kHz) before it loses messages; 100 lost blocks of samples under load in composed
lockstep runs (test/test_dds_run.py). ``goal`` and ``/diagnostics`` are low-rate (depth 10).
``/clock`` is reliable so that every lockstep tick reaches the trajectory node. ``move_start``
(one event per run) is reliable and transient-local: a recorder or a stage that joins later
still receives it.
``~/run_summary`` (the stage's end-of-run statistics) is reliable and transient-local, depth 1:
a reader that joins after the run still gets it while the stage is up.
``safe_stop`` (each node's latched safe stop, on every change) is reliable and transient-local,
depth 10: a trajectory node that starts (or restarts) after a trip still sees it (a late joiner
gets each writer's last changes in order, so it ends in the current state), and a reader's
history holds the changes of several writers that arrive together (depth 1 kept only the
newest of them: the stage's and the controller's start-up states overwrote each other).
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
    "MOVE_START",
    "REFERENCE",
    "RUN_SUMMARY",
    "SAFE_STOP",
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


JOINT_STATES = control_stream(2000)
REFERENCE = control_stream(2000)
COMMAND = control_stream(2000)
CONTROLLER_STATE = control_stream(2000)
CLOCK = control_stream(2000)
GOAL = control_stream(10)
DIAGNOSTICS = control_stream(10)
MOVE_START = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
RUN_SUMMARY = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
SAFE_STOP = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
