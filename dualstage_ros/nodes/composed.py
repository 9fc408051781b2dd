"""Loop nodes in one process on one EventsExecutor (ROS 2 composition, Python style).

``python -m dualstage_ros.nodes.composed [--nodes LIST] --ros-args --params-file FILE`` (or the
``dualstage_composed`` executable) runs the chosen nodes with their usual names, parameters and
topics (a ``-r __ns:=/axis`` remap moves them all), so the same YAML applies.

``--nodes``: ``all`` (default: ``trajectory_generator``, ``pcsmc_controller`` and
``stage_simulator``) or a ``+``-joined subset of ``trajectory``, ``controller``, ``stage``, e.g.
``stage+controller``: the recommended realtime layout at 1 kHz and above (docs/nodes.md), the
controller beside the stage as ros2_control's controller_manager runs controllers beside the
hardware interface, the trajectory generator in its own process. ``excitation`` (the
identification experiment, in place of the trajectory generator and the controller):
``stage+excitation``, the realtime layout of ``dualstage identify --run``.

The loop's topics published in this process (stage: ``/clock``, ``joint_states``; controller:
``command``; trajectory: ``reference``) are handed to the other nodes of the process by a
:class:`LocalBus` (no DDS round trip, no executor dispatch) and still published over DDS for
everyone else (the nodes of other processes, recorder, tools). In lockstep the result equals
the separate processes (and ``core.simulate``) sample for sample. The process exits when the
stage's run is done and ``exit_when_done`` is true (when the stage runs here).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence

from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from ..core.errors import ConfigurationError
from ._common import LocalBus, run_nodes
from .pcsmc_controller import PCSMCControllerNode
from .stage_simulator import StageSimulator
from .trajectory_generator import TrajectoryGenerator

__all__ = ["ROLES", "build_nodes", "main", "parse_roles"]

#: role -> the topics its node publishes on the loop (carried by the LocalBus)
ROLES: dict[str, frozenset[str]] = {
    "trajectory": frozenset({"reference"}),
    "controller": frozenset({"command"}),
    "stage": frozenset({"/clock", "joint_states"}),
    "excitation": frozenset({"command", "reference"}),
}


def parse_roles(text: str) -> tuple[str, ...]:
    """``"all"`` or ``"stage+controller"`` -> roles in start order (trajectory, controller,
    stage); raises :class:`ConfigurationError` naming the unknown role."""
    text = text.strip()
    if text == "all":
        return ("trajectory", "controller", "stage")
    names = [x.strip() for x in text.split("+") if x.strip()]
    bad = [x for x in names if x not in ROLES]
    if "excitation" in names and ("controller" in names or "trajectory" in names):
        bad.append("excitation with controller/trajectory")
    if bad or not names:
        what = f" ({', '.join(bad)})" if bad else ""
        raise ConfigurationError(
            f"--nodes = {text!r}{what}: expected 'all' or a '+'-joined subset of "
            f"{', '.join(ROLES)} (e.g. 'stage+controller'; excitation stands in for the "
            "controller and the trajectory)"
        )
    return tuple(r for r in ROLES if r in names)


def build_nodes(
    bus: LocalBus | None = None, roles: Sequence[str] = ("trajectory", "controller", "stage")
) -> list[Node]:
    """The nodes of ``roles`` (the stage configured and activated when ``autostart``); with
    ``bus`` the loop's topics between them are delivered in-process (they are still
    published). ``bus.topics`` should be those published by ``roles`` (:data:`ROLES`)."""
    nodes: list[Node] = []
    if "trajectory" in roles:
        nodes.append(TrajectoryGenerator(bus=bus))
    if "controller" in roles:
        nodes.append(PCSMCControllerNode(bus=bus))
    if "excitation" in roles:
        from .excitation import ExcitationNode

        nodes.append(ExcitationNode(bus=bus))
    if "stage" in roles:
        stage = StageSimulator(bus=bus)
        stage.autostart()
        nodes.append(stage)
    return nodes


def main(args: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog="dualstage_composed", description="loop nodes in one process (docs/nodes.md)"
    )
    parser.add_argument(
        "--nodes",
        default="all",
        help="'all' (default) or a '+'-joined subset of trajectory, controller, stage",
    )
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        roles = parse_roles(opts.nodes)
    except ConfigurationError as exc:
        print(f"dualstage_composed: error: {exc}", file=sys.stderr)
        return 2
    topics = frozenset().union(*(ROLES[r] for r in roles))
    bus = LocalBus(topics)
    nodes_built: list[Node] = []

    def factory() -> list[Node]:
        nodes_built.extend(build_nodes(bus, roles))
        return nodes_built

    def done() -> bool:
        if _aborted(nodes_built):
            _flush(nodes_built)
            return True
        stages = [n for n in nodes_built if isinstance(n, StageSimulator)]
        if not (stages and stages[0].done and stages[0].cfg.exit_when_done):
            return False
        _flush(nodes_built)
        return True

    def exit_code() -> int:
        from .excitation import ABORT_EXIT

        return ABORT_EXIT if _aborted(nodes_built) else 0

    return run_nodes("dualstage_composed", factory, argv, done=done, bus=bus, exit_code=exit_code)


def _aborted(nodes: Sequence[Node]) -> bool:
    """An identification experiment in this process aborted (it exits with status 3)."""
    return any(bool(getattr(n, "aborted", False)) for n in nodes)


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
