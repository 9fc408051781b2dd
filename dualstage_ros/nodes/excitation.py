"""``excitation`` node: the identification experiment of ``dualstage identify --run``.

Takes the place of the trajectory generator and the controller: subscribes ``joint_states``
(and ``/clock``, so the lockstep stage sees its clock reader), answers every state with a
``command`` (echoing the state stamp, as the controller does) computed by
:class:`~dualstage_ros.core.excitation.StageExcitation` -- a bounded closed-loop staircase of
the coarse stage, then feedforward doublets of the fine stage about a weak hold, the other stage
held -- and publishes the end-point target on ``reference`` (so the bag reads as any run's:
``bag.load_run``). Each command carries ``excitation.horizon_periods`` pairs (the inputs planned
for the next periods, ``core.timing``): a late answer or a late tick of a realtime stage applies
the planned excitation.

Safety: the excitation is bounded (staircase amplitude, ``excitation.u_max``); a stage that
leaves its window aborts the experiment: the node publishes zero, logs the reason and exits
with status 3 (the launcher names it with its log). After the experiment it publishes zero.

Parameters: ``control_rate_hz``, ``nominal.*`` (the PD gains use the nominal b), ``mode``,
``rt_priority``, ``wait_for_recorder`` and ``excitation.*`` (``ExcitationConfig``).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import qos
from ..conversions import (
    fill_command,
    fill_command_plan,
    fill_move_start,
    fill_reference,
    joint_states_to_sample,
    make_command,
    make_move_start,
    make_reference,
)
from ..core.errors import DualStageError
from ..core.excitation import ExcitationConfig, ExcitationStatus, StageExcitation
from ..core.model import DualStageModel
from ..core.simulate import period_ns
from ..core.spec import from_flat
from ..core.trajectory import RefSample
from ..params import ParameterGuard, prefixed_specs
from ._common import (
    LocalBus,
    common_specs,
    recorder_spec,
    run_nodes,
    set_rt_priority,
    wait_for_readers,
)

__all__ = ["ExcitationNode", "main"]

NODE_NAME = "excitation"
ABORT_EXIT = 3


@dataclass(frozen=True)
class _Config:
    period_ns: int
    nominal: DualStageModel
    excitation: ExcitationConfig
    rt_priority: int
    wait_for_recorder: bool


def _specs() -> dict[str, Any]:
    specs = common_specs()
    specs.update(prefixed_specs(ExcitationConfig, "excitation."))
    specs["wait_for_recorder"] = recorder_spec()
    return specs


def _build(v: Mapping[str, Any]) -> _Config:
    nominal = from_flat(DualStageModel, v, "nominal.", strict=False)
    exc = from_flat(ExcitationConfig, v, "excitation.", strict=False)
    return _Config(
        period_ns(float(v["control_rate_hz"])),
        nominal,
        exc,
        int(v["rt_priority"]),
        bool(v["wait_for_recorder"]),
    )


def _ignore(_msg: Any) -> None:
    return None


class ExcitationNode(Node):
    """joint_states -> command of the identification experiment (module docstring)."""

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._bus = bus
        self.params = ParameterGuard(
            self, _specs(), _build, read_only=tuple(_specs()), on_change=None
        )
        cfg = self.params.config
        self.cfg = cfg
        set_rt_priority(self, cfg.rt_priority)
        self.exc = StageExcitation(cfg.nominal, cfg.excitation, cfg.period_ns * 1e-9)
        self._horizon = cfg.excitation.horizon_periods
        self._cmd = make_command(self._horizon)
        self._ref = make_reference()
        self._answered = -1
        self._readers_ok = False
        self.aborted = False
        self.steps = 0
        self._pub_cmd = self.create_publisher(Float64MultiArray, "command", qos.COMMAND)
        self._pub_ref = self.create_publisher(JointState, "reference", qos.REFERENCE)
        # the experiment's start (after arming, realtime): the stage counts its duration from
        # it and the bag's time axis starts there (as a move's start)
        self._event = make_move_start()
        self._pub_event = self.create_publisher(Float64MultiArray, "move_start", qos.MOVE_START)
        self._started = False
        # composed with the stage (``dualstage_composed --nodes stage+excitation``): its samples
        # in-process, the command handed back before its next tick
        if bus is None or not bus.carries("joint_states"):
            self.create_subscription(JointState, "joint_states", self._on_state, qos.JOINT_STATES)
        else:
            bus.subscribe("joint_states", self._on_state)
        # the node stands in for the trajectory generator and the controller: it holds the
        # readers the stage's start rule counts for both (/clock and, in realtime, a second
        # joint_states reader: the trajectory's; reference: the controller's)
        self.create_subscription(Clock, "/clock", _ignore, qos.CLOCK)
        self.create_subscription(JointState, "reference", _ignore, qos.REFERENCE)
        if str(self.get_parameter("mode").value) == "realtime":
            self.create_subscription(JointState, "joint_states", _ignore, qos.JOINT_STATES)
        self.get_logger().info(
            f"excitation: coarse +-{cfg.excitation.coarse_amplitude_m:g} m for "
            f"{cfg.excitation.coarse_s:g} s, fine doublets to +-{cfg.excitation.fine_amplitude_m:g}"
            " m for "
            f"{cfg.excitation.fine_s:g} s, |u| <= {cfg.excitation.u_max:g}, horizon "
            f"{self._horizon} periods"
        )

    def _gate_readers(self) -> None:
        self._readers_ok = True
        rec = int(self.cfg.wait_for_recorder)
        here = self._bus is not None and self._bus.carries("command")
        if not (
            wait_for_readers(self._pub_cmd, (0 if here else 1) + rec, 5.0)
            and wait_for_readers(self._pub_ref, rec, 5.0)
        ):
            self.get_logger().warning("readers of command/reference not matched after 5 s")

    def _on_state(self, msg: JointState) -> None:
        st = msg.header.stamp
        stamp = st.sec * 1_000_000_000 + st.nanosec
        if stamp <= self._answered:  # lockstep re-publish (or stale): the cached answer
            if stamp == self._answered:
                self._pub_cmd.publish(self._cmd)
            return
        if not self._readers_ok:
            self._gate_readers()
        u1: float | None = None
        u2 = 0.0
        plan: list[float] = []
        try:
            sample = joint_states_to_sample(msg)
        except DualStageError as exc:
            self.get_logger().warning(f"joint_states refused ({exc}): zero command")
            u1, u2 = 0.0, 0.0
        else:
            y1, y2 = sample.positions
            vel = sample.velocities
            t = stamp * 1e-9
            if vel is None:
                plan = self.exc.plan(t, y1, y2, None, None, self._horizon)
            else:
                plan = self.exc.plan(t, y1, y2, vel[0], vel[1], self._horizon)
            if not self._started and self.exc.started_at is not None:
                self._started = True
                fill_move_start(self._event, stamp, 0.0, 0.0, y1 + y2, 0, True)
                self._pub_event.publish(self._event)  # transient-local
                self.get_logger().info(
                    f"experiment started at {stamp} ns (armed: the loop on time for "
                    f"{self.cfg.excitation.arm_s:g} s)"
                )
            r1, r2 = self.exc.targets(self.exc.elapsed(t))
            fill_reference(self._ref, stamp, RefSample(r1 + r2, 0.0, 0.0))
            self._pub_ref.publish(self._ref)
            if self._bus is not None:
                self._bus.deliver("reference", self._ref)
        if u1 is None:
            fill_command_plan(self._cmd, plan, stamp)
        else:
            fill_command(self._cmd, u1, u2, stamp)
        self._pub_cmd.publish(self._cmd)
        if self._bus is not None:
            self._bus.deliver("command", self._cmd)
        self._answered = stamp
        self.steps += 1
        if self.exc.status is ExcitationStatus.ABORTED and not self.aborted:
            self.aborted = True
            self.get_logger().error(f"identification experiment ABORTED: {self.exc.reason}")


def main(args: Sequence[str] | None = None) -> int:
    holder: list[ExcitationNode] = []

    def factory() -> list[Node]:
        holder.append(ExcitationNode())
        return [holder[0]]

    return run_nodes(
        NODE_NAME,
        factory,
        args,
        done=lambda: bool(holder) and holder[0].aborted,
        exit_code=lambda: ABORT_EXIT if holder and holder[0].aborted else 0,
    )


if __name__ == "__main__":
    sys.exit(main())
