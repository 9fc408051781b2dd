"""All three nodes in one process on one EventsExecutor (ROS 2 composition, Python style).

``python -m dualstage_ros.nodes.composed --ros-args --params-file config/dualstage.yaml`` (or the
``dualstage_composed`` executable) runs ``trajectory_generator``, ``pcsmc_controller`` and
``stage_simulator`` with their usual names, parameters and topics (a ``-r __ns:=/axis`` remap
moves all three), so the same YAML applies and, in lockstep, the result equals the separate
processes (and ``core.simulate``) sample for sample. The loop's topics between the three
(``/clock``, ``joint_states``, ``reference``, ``command``) are handed over in-process by a
:class:`LocalBus` (no DDS round trip, no executor dispatch) and still published over DDS for
everyone else (recorder, tools). The process exits when the stage's run is done and
``exit_when_done`` is true.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Sequence

from rclpy.node import Node

from ._common import LocalBus, run_nodes
from .pcsmc_controller import PCSMCControllerNode
from .stage_simulator import StageSimulator
from .trajectory_generator import TrajectoryGenerator

__all__ = ["build_nodes", "main"]


def build_nodes(
    bus: LocalBus | None = None,
) -> tuple[TrajectoryGenerator, PCSMCControllerNode, StageSimulator]:
    """The three nodes (the stage configured and activated when ``autostart``); with ``bus``
    the loop's topics between them are delivered in-process (they are still published)."""
    traj = TrajectoryGenerator(bus=bus)
    ctrl = PCSMCControllerNode(bus=bus)
    stage = StageSimulator(bus=bus)
    stage.autostart()
    return traj, ctrl, stage


def main(args: Sequence[str] | None = None) -> int:
    holder: list[StageSimulator] = []

    bus = LocalBus()

    def factory() -> list[Node]:
        nodes = build_nodes(bus)
        holder.append(nodes[2])
        return list(nodes)

    def done() -> bool:
        if not (bool(holder) and holder[0].done and holder[0].cfg.exit_when_done):
            return False
        _flush(nodes_built)
        return True

    nodes_built: list[Node] = []

    def factory_all() -> list[Node]:
        nodes_built.extend(factory())
        return nodes_built

    return run_nodes("dualstage_composed", factory_all, args, done=done, bus=bus)


def _flush(nodes: Sequence[Node], timeout_s: float = 2.0) -> None:
    """Before the process exits: let every subscriber in other processes (the recorder)
    acknowledge the last samples of every publisher of ``nodes`` (reliable QoS), or give up
    after ``timeout_s`` per publisher."""
    from rclpy.duration import Duration

    for node in nodes:
        for pub in list(node.publishers):
            with contextlib.suppress(Exception):  # best effort at exit
                pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


if __name__ == "__main__":
    sys.exit(main())
