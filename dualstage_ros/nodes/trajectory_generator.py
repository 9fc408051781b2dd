"""``trajectory_generator`` node: the time-optimal bang-bang reference (``core.trajectory``).

Publishes ``reference`` (sensor_msgs/JointState: name [endpoint], position [m], velocity [m/s],
effort = [acceleration m/s^2], stamp = the time the sample is for). The acceleration is the
average over the control period that starts at the stamp, ``(v_r(t + dt) - v_r(t)) / dt``
(``ReferenceGenerator(..., average_period_s=dt)``, as ``core.simulate`` feeds it forward):

- lockstep: once per ``/clock`` tick, stamped with the tick, ``ReferenceGenerator.sample(t_k)``
  (the same tick again re-publishes the same sample: the stage's re-publish after a timeout);
- realtime: on a steady wall-clock timer at ``control_rate_hz``, stamped with the wall-clock time
  (``time.time_ns()``, the stage's clock). The reference rests at the start position until the
  start gate opens (below); its time axis then starts at a grid stamp of the stage a few periods
  ahead (``t_start = s_last + max(start_lead_periods, lead_periods + 1) * T``).

Start gate (``core.arming``, docs/nodes.md "Arm before moving"): the first move is held until

- realtime: the loop is armed, ``arm_periods`` clean consecutive periods (each state answered
  by a ``command`` before the next state, stamps on the grid, each state received within
  ``arm_max_latency_periods`` of its stamp); after ``arm_timeout_s`` without it the loop is
  reported as not on time (error log) and, with ``arm_timeout_action = hold`` (default), the
  stage stays at rest until the loop arms; ``start`` moves anyway (``armed = 0`` in the event);
- ``start_when_subscribed`` (``"topic[:count], ..."``): that many subscribers other than the
  loop's own nodes are matched on each topic (a ``ros2 bag record``, Foxglove);
- ``wait_for_start``: the ``~/start`` service (std_srvs/Trigger) was called;
- no node of the loop reports a latched safe stop on ``safe_stop`` (below).

When it opens, the node publishes ``move_start`` (std_msgs/Float64MultiArray, reliable,
transient-local; ``conversions.make_move_start``: the start stamp, targets, start position,
clean periods, armed). In lockstep the origin is sim time 0 and the gate holds the stage's step 0
(stage ``wait_for_move_start``); ``/clock`` ticks before it opens are not answered.

``goal`` (std_msgs/Float64, metres) re-plans at any time from the reference state at the current
time (eq 7, ``ReferenceGenerator.set_goal``); non-finite goals are refused and logged.

Safe stops (issue 9; ``safe_stop``, diagnostic_msgs/DiagnosticStatus from the stage host and the
controller, ``core.safety.SafeStops``): while any is latched the start gate stays closed and every
goal is refused (counted as ``goals_refused_latched``), because the stage ignores commands until
``~/reset``. Realtime, after the gate opened: the reference follows the measured state (as in a
controller outage, below), so the controller sees no following error and is not tripped as well;
when the last stop is released, the reference holds the measured end point (a reset never starts
a motion: send a goal). Lockstep: the gate and the goals only.

Start position: ``start_position_m`` (parameter) unless ``start_from_measured`` is true; then the
generator waits for the first ``joint_states`` and starts at rest at the measured end point
``y1 + y2`` (bumpless start when the stage is not where the configuration says, e.g. after a
restart). Parameters: ``control_rate_hz``, ``nominal.*`` (the coarse model shapes the
reference), every ``flat_specs(TrajectoryConfig)`` name, ``mode``, ``start_from_measured``,
``rt_priority``, the start gate's (above). A run-time change of the trajectory parameters
restarts the plan at the current time from the current reference position.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from .. import qos
from ..conversions import (
    command_stamp_ns,
    fill_move_start,
    fill_reference,
    goal_value,
    joint_states_to_sample,
    make_move_start,
    make_reference,
    safe_stop_from_msg,
    time_to_ns,
)
from ..core.arming import ArmingConfig, ArmingMonitor, StartGate, parse_subscriber_list
from ..core.errors import DualStageError
from ..core.limits import LimitsConfig, TravelLimits, move_peaks, reference_limits
from ..core.model import DualStageModel
from ..core.safety import SafeStopChange, SafeStops
from ..core.simulate import period_ns
from ..core.spec import from_flat
from ..core.trajectory import ReferenceGenerator, RefSample, ReplanResult, TrajectoryConfig
from ..diagnostics import DiagnosticsPublisher, LoopStats, NodeHealth, health_status
from ..params import ParameterGuard, node_spec, prefixed_specs
from ._common import (
    LocalBus,
    common_specs,
    recorder_spec,
    run_nodes,
    set_rt_priority,
    steady_clock,
    wait_for_readers,
)

__all__ = ["TrajectoryGenerator", "TrajectoryNodeConfig", "main"]

NODE_NAME = "trajectory_generator"
#: the loop's own nodes: not counted as external subscribers by ``start_when_subscribed``
LOOP_NODES = frozenset({"trajectory_generator", "pcsmc_controller", "stage_simulator"})


def _end_state(m: Any) -> tuple[float, float]:
    """End point ``y1 + y2`` [m] and its velocity [m/s] (0 without velocities) of a sample."""
    vel = m.velocities
    return m.positions[0] + m.positions[1], 0.0 if vel is None else vel[0] + vel[1]


#: parameters that change the plan (refused while a safe stop is latched)
_PLAN_PARAMS = frozenset(prefixed_specs(TrajectoryConfig))


@dataclass(frozen=True)
class TrajectoryNodeConfig:
    control_rate_hz: float
    period_ns: int
    nominal: DualStageModel
    trajectory: TrajectoryConfig
    mode: str
    start_from_measured: bool
    rt_priority: int
    outage_periods: int = 50
    wait_for_recorder: bool = False
    arming: ArmingConfig | None = None  # None: lockstep (no arming)
    arm_timeout_s: float = 10.0
    arm_timeout_action: str = "hold"
    start_when_subscribed: tuple[tuple[str, int], ...] = ()
    wait_for_start: bool = False
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    lead_periods: int = 1


def _specs() -> dict[str, Any]:
    specs = common_specs()
    specs.update(prefixed_specs(TrajectoryConfig))
    specs["start_from_measured"] = node_spec(
        "start_from_measured",
        False,
        "start at rest at the first measured end point y1 + y2 instead of start_position_m",
    )
    specs["outage_periods"] = node_spec(
        "outage_periods",
        50,
        "realtime: control periods without a controller step (controller_state) before the "
        "loop counts as broken (the "
        "reference then follows the measured state; it re-plans from there when commands resume)",
        lo=1,
        hi=100000,
    )
    specs["lead_periods"] = node_spec(
        "lead_periods",
        1,
        "realtime: publish each sample this many control periods ahead of its time (at least "
        "the controller's horizon_periods, so a command's planned pairs carry the reference's "
        "feedforward; 1 = the next sample of the grid)",
        lo=1,
        hi=32,
    )
    specs["wait_for_recorder"] = recorder_spec()
    specs["arm_periods"] = node_spec(
        "arm_periods",
        200,
        "realtime: clean consecutive periods (state answered within its period, stamps on the "
        "grid) before the first move starts (0 = no arming)",
        lo=0,
        hi=1000000,
    )
    specs["arm_timeout_s"] = node_spec(
        "arm_timeout_s",
        10.0,
        "realtime: after this wall time from the first state without arming, report the loop "
        "as not on time (error log) and apply arm_timeout_action (0 = never)",
        unit="s",
        lo=0.0,
        hi=3600.0,
    )
    specs["arm_timeout_action"] = node_spec(
        "arm_timeout_action",
        "hold",
        "realtime, loop not armed after arm_timeout_s: 'hold' keeps the stage at rest (the move "
        "starts once the loop is on time; safe default), 'start' moves anyway on the late loop",
        choices=("hold", "start"),
    )
    specs["arm_max_latency_periods"] = node_spec(
        "arm_max_latency_periods",
        1.0,
        "realtime arming: a state received later than this after its stamp is not clean",
        unit="periods",
        lo=0.01,
        hi=100.0,
    )
    specs["start_lead_periods"] = node_spec(
        "start_lead_periods",
        5,
        "realtime: the first move starts this many periods after the newest state when the "
        "gate opens (a grid stamp ahead of every reference sample already published)",
        lo=1,
        hi=10000,
    )
    specs["start_when_subscribed"] = node_spec(
        "start_when_subscribed",
        "",
        "hold the first move until subscribers other than the loop's nodes are matched: "
        "'topic[:count], ...' (e.g. 'joint_states, reference, command'; '' = no wait)",
    )
    specs["wait_for_start"] = node_spec(
        "wait_for_start",
        False,
        "hold the first move until the ~/start service (std_srvs/Trigger) is called",
    )
    return specs


def _build(v: Mapping[str, Any]) -> TrajectoryNodeConfig:
    nominal = from_flat(DualStageModel, v, "nominal.", strict=False)
    traj = from_flat(
        TrajectoryConfig, {k: v[k] for k in v if k in prefixed_specs(TrajectoryConfig)}
    )
    rate = float(v["control_rate_hz"])
    pns = period_ns(rate)
    arming = None
    if str(v["mode"]) == "realtime":
        arming = ArmingConfig(
            pns,
            arm_periods=int(v["arm_periods"]),
            max_state_latency_periods=float(v["arm_max_latency_periods"]),
            lead_periods=int(v["start_lead_periods"]),
        )
    limits = from_flat(LimitsConfig, v, "limits.", strict=False)
    travel = TravelLimits(limits.travel)  # a target outside is refused at start-up / on a set
    for i, target in enumerate(traj.targets_m):
        travel.require(f"targets_m[{i}]", target)
    return TrajectoryNodeConfig(
        rate,
        pns,
        nominal,
        traj,
        str(v["mode"]),
        bool(v["start_from_measured"]),
        int(v["rt_priority"]),
        outage_periods=int(v["outage_periods"]),
        wait_for_recorder=bool(v["wait_for_recorder"]),
        arming=arming,
        arm_timeout_s=float(v["arm_timeout_s"]),
        arm_timeout_action=str(v["arm_timeout_action"]),
        start_when_subscribed=parse_subscriber_list(str(v["start_when_subscribed"])),
        wait_for_start=bool(v["wait_for_start"]),
        limits=limits,
        lead_periods=int(v["lead_periods"]),
    )


class TrajectoryGenerator(Node):
    """Reference publisher over ``core.trajectory.ReferenceGenerator`` (see module doc)."""

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._bus = bus
        self._stops = SafeStops()  # the loop's latched safe stops (before the parameter veto)
        self.params = ParameterGuard(
            self,
            _specs(),
            _build,
            read_only=(
                "control_rate_hz",
                "mode",
                "rt_priority",
                "arm_periods",
                "arm_max_latency_periods",
                "start_lead_periods",
            ),
            on_change=self._on_params,
            veto=self._veto_params,
        )
        cfg = self.params.config
        self.cfg = cfg
        self.lockstep = cfg.mode == "lockstep"
        set_rt_priority(self, cfg.rt_priority)
        self.gen: ReferenceGenerator | None = None
        if not cfg.start_from_measured:
            self.gen = self._generator(cfg.trajectory, 0.0)
        self._msg = make_reference()
        self._last_stamp: int | None = None
        self._pending_tick: int | None = None
        self._t0_ns: int | None = None  # realtime: the move's origin (the gate opened)
        self.published = 0
        self.goals_accepted = 0
        self.goals_refused = 0
        self.goals_refused_travel = 0  # issue 9: outside the travel limits
        self.goals_refused_latched = 0  # issue 9: a safe stop of the loop is latched
        self._pub = self.create_publisher(JointState, "reference", qos.REFERENCE)
        self._readers_ok = False
        self.create_subscription(Float64, "goal", self._on_goal, qos.GOAL)
        self._state_sub: Any = None
        if cfg.start_from_measured or not self.lockstep:
            self._state_sub = self.create_subscription(
                JointState, "joint_states", self._on_state, qos.JOINT_STATES
            )
        if self.lockstep and bus is not None and bus.carries("/clock"):  # composed with the stage
            bus.subscribe("/clock", self._on_clock)
        elif self.lockstep:
            self.create_subscription(Clock, "/clock", self._on_clock, qos.CLOCK)
        else:
            self.create_timer(cfg.period_ns * 1e-9, self._on_timer, clock=steady_clock())
        # loop supervision (issue 5, realtime): when the controller stops answering (killed,
        # restarting) the reference follows the measured state, and when commands come back it
        # re-plans from where the stage is, so a restarted controller resumes without a jump
        self._stats = LoopStats()
        self._cmd_mono: int | None = None
        self.outage = False
        self.outages = 0
        self._meas: Any = None
        self._outage_sub: Any = None
        # safe stops of the loop's nodes (module doc): gate, goals, follow the measured state
        self._latch_follow = False  # realtime: following the measured state for a latch
        self._hold_on_resume = False  # a latch was seen: the next resume holds, not moves
        self.create_subscription(DiagnosticStatus, "safe_stop", self._on_safe_stop, qos.SAFE_STOP)
        if not self.lockstep:
            self.create_subscription(
                Float64MultiArray,
                "controller_state",
                self._on_command_seen,
                qos.CONTROLLER_STATE,
            )
        # start gate (module doc): arming (realtime), external subscribers, the start signal
        self._arm = ArmingMonitor(cfg.arming) if cfg.arming is not None else None
        self._gate = StartGate(
            subscribers=cfg.start_when_subscribed,
            wait_for_signal=cfg.wait_for_start,
            arm=self._arm is not None,
        )
        self._first_state_mono: int | None = None
        self._timer_mono: int | None = None
        self._k_pub: int | None = None  # realtime: grid index of the newest sample published
        self._held_tick: int | None = None
        self._gate_log_mono = 0
        self._arm_err_mono = 0
        self._event_msg = make_move_start()
        self._pub_event = self.create_publisher(Float64MultiArray, "move_start", qos.MOVE_START)
        self.create_service(Trigger, "~/start", self._on_start)
        self._cmd_sub: Any = None
        if self._arm is not None:  # the answers the arming judges (echoed stamps)
            self._cmd_sub = self.create_subscription(
                Float64MultiArray, "command", self._on_arm_command, qos.COMMAND
            )
        self._gate_timer: Any = self.create_timer(0.01, self._poll_gate, clock=steady_clock())
        self._diag = DiagnosticsPublisher(self, self._collect_diagnostics)
        if self._arm is None and not cfg.start_when_subscribed and not cfg.wait_for_start:
            self._gate.try_open({}, True)  # lockstep without conditions: open at once
            self._open_gate()

    # -- start gate ---------------------------------------------------------------------------
    @property
    def started(self) -> bool:
        """Whether the start gate has opened (the first move may run)."""
        return self._gate.opened

    def external_subscribers(self) -> dict[str, int]:
        """Subscribers of each ``start_when_subscribed`` topic that are not loop nodes."""
        out: dict[str, int] = {}
        for topic, _need in self.cfg.start_when_subscribed:
            try:
                infos = self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))
            except Exception:  # a bad name was refused at start-up; graph errors: retry
                infos = []
            out[topic] = sum(1 for i in infos if i.node_name not in LOOP_NODES)
        return out

    def _poll_gate(self) -> None:
        if self._gate.opened:
            return
        arm = self._arm
        armed = arm is None or arm.armed
        mono = time.monotonic_ns()
        if arm is not None and not armed and self._first_state_mono is not None:
            limit = self.cfg.arm_timeout_s
            if limit > 0.0 and mono - self._first_state_mono > limit * 1e9:
                if self.cfg.arm_timeout_action == "start":
                    self.get_logger().warning(
                        f"the loop did not arm within arm_timeout_s = {limit:g} s: starting "
                        f"anyway (arm_timeout_action = start; {arm.summary()})"
                    )
                    armed = True
                elif mono - self._arm_err_mono > 2_000_000_000:
                    self._arm_err_mono = mono
                    self.get_logger().error(
                        f"the loop is not on time after arm_timeout_s = {limit:g} s: first move "
                        f"held at rest until it arms (arm_timeout_action = hold; {arm.summary()})"
                    )
        if arm is not None and arm.last_stamp_ns < 0:
            armed = False  # no state yet: no grid to start on
        external = self.external_subscribers() if self.cfg.start_when_subscribed else {}
        stops = self._stops.summary()
        if not self._gate.try_open(external, armed, stops):
            if mono - self._gate_log_mono > 2_000_000_000:
                self._gate_log_mono = mono
                why = "; ".join(self._gate.waiting_for(external, armed, stops))
                self.get_logger().info(f"first move held: waiting for {why}")
            return
        self._open_gate()

    def _open_gate(self) -> None:
        arm = self._arm
        if arm is None:  # lockstep: the origin is sim time 0
            origin = 0
        else:
            # at least one period beyond the samples published ahead (lead_periods), so the
            # sample of the start is published as far ahead as every later one
            origin = arm.start_stamp_ns(self.cfg.lead_periods + 1, time.time_ns())
            self._t0_ns = origin
            last = self._last_stamp  # the newest rest sample published (on the grid)
            if last is not None and (origin - last) % self.cfg.period_ns == 0:
                self._k_pub = (last - origin) // self.cfg.period_ns
            if self._cmd_sub is not None:
                self.destroy_subscription(self._cmd_sub)
                self._cmd_sub = None
        if self._gate_timer is not None:
            self.destroy_timer(self._gate_timer)
            self._gate_timer = None
        gen = self.gen
        first = self.cfg.trajectory.targets_m
        start = gen.sample(0.0).position if gen is not None else float("nan")
        target = first[0] if first else start
        final = gen.final_target if gen is not None else target
        clean = arm.clean_run if arm is not None else 0
        armed = arm is None or arm.armed
        fill_move_start(self._event_msg, origin, target, final, start, clean, armed)
        self._pub_event.publish(self._event_msg)  # transient-local: late readers get it too
        detail = f"; {arm.summary()}" if arm is not None else ""
        self.get_logger().info(f"start gate open: the first move starts at {origin} ns{detail}")
        held, self._held_tick = self._held_tick, None
        if held is not None:  # lockstep: answer the tick that arrived while the gate was closed
            self._tick(held)

    def _on_start(self, request: Any, response: Any) -> Any:
        """``~/start``: the start signal (``wait_for_start``)."""
        if self._gate.signal():
            response.success = True
            response.message = "start signal received" + (
                "" if not self.cfg.wait_for_start else ": the first move starts when the gate opens"
            )
        else:
            response.success = False
            response.message = "already started"
        return response

    def _on_arm_command(self, msg: Float64MultiArray) -> None:
        arm = self._arm
        stamp = command_stamp_ns(msg)
        if arm is not None and stamp is not None:
            arm.answer(stamp)

    # -- time ---------------------------------------------------------------------------------
    def now_s(self) -> float:
        """Current time on the reference's axis [s]."""
        if self.lockstep:
            return (self._last_stamp or 0) * 1e-9
        t0 = self._t0_ns
        if t0 is None:
            return 0.0
        last = self._last_stamp
        if last is not None and last > t0:  # the newest sample published (ahead of now)
            return (last - t0) * 1e-9
        return max(0.0, (time.time_ns() - t0) * 1e-9)

    def _generator(self, traj: TrajectoryConfig, t0: float) -> ReferenceGenerator:
        """The reference of ``traj`` from ``t0`` [s]; its acceleration is the average over the
        control period, ``(v_r(t + dt) - v_r(t)) / dt``, as in ``core.simulate``."""
        cfg = self.cfg
        gen = ReferenceGenerator(
            cfg.nominal.coarse,
            traj,
            t0=t0,
            average_period_s=cfg.period_ns * 1e-9,
            travel=TravelLimits(cfg.limits.travel),
        )
        lim = reference_limits(cfg.nominal.coarse, traj.alpha)
        self.get_logger().info(
            f"plan: {len(gen.segments)} move(s) ending at {gen.end_time:.6f} s; reference "
            f"|v| < {lim.max_velocity_mps:.4g} m/s, |a| < {lim.max_acceleration_mps2:.4g} m/s^2 "
            f"(alpha {traj.alpha:g}); travel [{cfg.limits.travel.min_m:g}, "
            f"{cfg.limits.travel.max_m:g}] m"
        )
        return gen

    def _send(self, msg: JointState | None = None) -> None:
        """Publish the (refilled) reference (or ``msg``), and hand it to a controller in this
        process."""
        if msg is None:
            msg = self._msg
        if not self._readers_ok:  # first message: the controller and the recorder matched
            self._readers_ok = True
            local = self._bus is not None and self._bus.carries("reference")
            need = (0 if local else 1) + int(self.cfg.wait_for_recorder)
            if not wait_for_readers(self._pub, need, 5.0):
                self.get_logger().warning("readers of reference not matched after 5 s")
        self._pub.publish(msg)
        if self._bus is not None:
            self._bus.deliver("reference", msg)

    # -- callbacks ----------------------------------------------------------------------------
    def _on_clock(self, msg: Clock) -> None:
        self._tick(time_to_ns(msg.clock))

    def _tick(self, stamp: int) -> None:
        """Publish the reference for sim time ``stamp`` [ns] (lockstep)."""
        if not self._gate.opened:  # the first move is held (module doc)
            self._held_tick = stamp
            return
        gen = self.gen
        if gen is None:  # start_from_measured: wait for the state of this tick
            self._pending_tick = stamp
            return
        if stamp != self._last_stamp:
            fill_reference(self._msg, stamp, gen.sample(stamp * 1e-9))
            self._last_stamp = stamp
            self._stats.tick(time.monotonic_ns())
        self._send()
        self.published += 1

    def _on_timer(self) -> None:
        now = time.time_ns()
        mono = time.monotonic_ns()
        self._stats.tick(mono)
        cmd = self._cmd_mono
        # this timer itself late (the process was not scheduled): the controller_state messages
        # of that time are still queued behind it, so judge the outage at the next tick
        prev, self._timer_mono = self._timer_mono, mono
        self_late = prev is not None and mono - prev > 2 * self.cfg.period_ns
        if (
            cmd is not None
            and not self.outage
            and not self_late
            and mono - cmd > self.cfg.outage_periods * self.cfg.period_ns
        ):
            self._enter_outage()
        # follow the stage (module doc); before the first move the reference keeps the start
        # position: the loop holds the stage there while it arms
        if (self.outage or self._latch_follow) and self._meas is not None and self._gate.opened:
            m = self._meas
            fill_reference(self._msg, m.stamp_ns, RefSample(*_end_state(m), 0.0))
            self._last_stamp = m.stamp_ns
            self._send()
            self.published += 1
            return
        gen = self.gen
        if gen is None:
            return
        t0 = self._t0_ns
        if t0 is None:  # the gate is closed: rest at the start position
            last = self._arm.last_stamp_ns if self._arm is not None else -1
            stamp = last + self.cfg.period_ns if last >= 0 else now
            # at rest: position only (gen.sample(0.0) carries the first period's average
            # acceleration, a feedforward kick to a loop that must hold still)
            fill_reference(self._msg, stamp, RefSample(gen.sample(0.0).position, 0.0, 0.0))
        else:
            # the sample for the time of the stage's grid t0 + k * period that is at least
            # lead_periods - 1/2 periods ahead: it reaches the controller before the state of
            # that time, which then uses it as is (no propagation), as in lockstep, and the
            # samples ahead give the command's horizon its feedforward
            pns = self.cfg.period_ns
            lead = self.cfg.lead_periods
            k = (now - t0 + pns // 2) // pns + lead
            # every grid sample once: a late tick of this timer publishes the ones it skipped
            # (bounded), so the controller never propagates a sample from far ahead
            done = self._k_pub
            if done is not None and done + 1 < k:
                for j in range(max(done + 1, k - 4 * lead - 4), k):
                    msg = make_reference()
                    fill_reference(msg, t0 + j * pns, gen.sample(j * pns * 1e-9))
                    self._send(msg)
                    self.published += 1
            self._k_pub = k
            stamp = t0 + k * pns
            fill_reference(self._msg, stamp, gen.sample(k * pns * 1e-9))
        self._last_stamp = stamp
        self._send()
        self.published += 1

    def _on_state(self, msg: JointState) -> None:
        try:
            sample = joint_states_to_sample(msg)
        except DualStageError:
            return
        if self.gen is None:
            y = sample.positions[0] + sample.positions[1]
            traj = dataclasses.replace(self.cfg.trajectory, start_position_m=y)
            t0 = sample.stamp_ns * 1e-9 if self.lockstep else 0.0
            self.gen = self._generator(traj, t0)
            self.get_logger().info(f"starting from the measured end point {y:.9g} m")
        arm = self._arm
        if arm is not None and not self._gate.opened:
            arm.state(sample.stamp_ns, time.time_ns())
            if self._first_state_mono is None:
                self._first_state_mono = time.monotonic_ns()
        if self._pending_tick is not None and self._pending_tick == sample.stamp_ns:
            tick, self._pending_tick = self._pending_tick, None
            self._tick(tick)
        if self.gen is not None and (self.lockstep or self._gate.opened):
            self.destroy_subscription(self._state_sub)
            self._state_sub = None

    def _on_goal(self, msg: Float64) -> None:
        try:
            target = goal_value(msg)
        except DualStageError as exc:
            self.goals_refused += 1
            self.get_logger().warning(f"goal refused: {exc}")
            return
        if self.gen is None:
            self.goals_refused += 1
            self.get_logger().warning(
                f"goal {target} m refused: no measured start position yet (start_from_measured)"
            )
            return
        if self._stops.active:
            self.goals_refused += 1
            self.goals_refused_latched += 1
            self.get_logger().warning(
                f"goal {target:.9g} m refused: safe stop latched ({self._stops.summary()}); "
                "reset it first (~/reset of that node)"
            )
            return
        t = self.now_s()
        result = self.gen.set_goal(target, t)
        if result.ok:
            self.goals_accepted += 1
            seg = self.gen.segments[-1] if self.gen.segments else None
            v_pk, a_pk = move_peaks(seg) if seg is not None else (0.0, 0.0)
            move = seg.t_final - t if seg is not None else 0.0
            self.get_logger().info(
                f"goal {target:.9g} m at t = {t:.6f} s: {result.value}, "
                f"move ends at {self.gen.end_time:.6f} s (move time {max(move, 0.0):.6f} s, "
                f"peak |v| {v_pk:.4g} m/s, peak |a| {a_pk:.4g} m/s^2)"
            )
        elif result is ReplanResult.REJECTED_OUT_OF_TRAVEL:
            self.goals_refused += 1
            self.goals_refused_travel += 1
            self.get_logger().warning(f"goal refused before planning: {self.gen.last_refusal}")
        else:
            self.goals_refused += 1
            self.get_logger().warning(f"goal {target} m at t = {t:.6f} s refused: {result.value}")

    # -- loop supervision (realtime) --------------------------------------------------------
    def _on_command_seen(self, msg: Float64MultiArray) -> None:
        """A ``controller_state``: the controller stepped with a reference (it publishes none
        for the zero commands it sends before it has one, nor for its watchdog's zero)."""
        self._cmd_mono = time.monotonic_ns()
        if self.outage and self._meas is not None:
            self._leave_outage()

    def _follow_measured(self, on: bool) -> None:
        """Subscribe to (or drop) the measured state the reference follows (outage, latch)."""
        if on and self._outage_sub is None:
            self._meas = None
            self._outage_sub = self.create_subscription(
                JointState, "joint_states", self._on_state_outage, qos.JOINT_STATES
            )
        elif not on and self._outage_sub is not None and not (self.outage or self._latch_follow):
            self.destroy_subscription(self._outage_sub)
            self._outage_sub = None

    def _on_safe_stop(self, msg: DiagnosticStatus) -> None:
        """A node's safe-stop state (module doc): hold the gate and the goals while latched;
        realtime, follow the measured state, and hold it when the last stop is released."""
        source, reason = safe_stop_from_msg(msg)
        change = self._stops.update(source, reason)
        log = self.get_logger()
        if change is SafeStopChange.LATCHED:
            self._hold_on_resume = True
            log.warning(
                f"safe stop latched by {source} ({reason}): goals refused"
                + ("" if self.lockstep else ", the reference follows the measured state")
                + " until it is reset"
            )
            if not self.lockstep and self._gate.opened and not self._latch_follow:
                self._latch_follow = True
                self._follow_measured(True)
        elif change is SafeStopChange.RELEASED:
            log.info(f"safe stop of {source} released; still latched: {self._stops.summary()}")
        elif change is SafeStopChange.ALL_RELEASED:
            if self._latch_follow:
                self._latch_follow = False
                m = self._meas
                if not self.outage and m is not None and self.gen is not None:
                    self._hold_measured(m)
                self._follow_measured(False)
            if not self.outage:  # else the resume of the controller holds (_leave_outage)
                self._hold_on_resume = False
            log.info(f"safe stop of {source} released: goals accepted again")

    def _hold_measured(self, m: Any) -> None:
        """Re-plan to hold the measured end point of sample ``m`` (after a safe stop)."""
        gen = self.gen
        assert gen is not None
        y, v = _end_state(m)
        gen.restart_from(y, v, self.now_s(), hold=True)
        self._hold_on_resume = False
        self.get_logger().info(
            f"after the safe stop: holding the measured end point {y:.9g} m (send a goal to move)"
        )

    def _enter_outage(self) -> None:
        self.outage = True
        self.outages += 1
        self._follow_measured(True)
        self.get_logger().warning(
            f"no controller step for {self.cfg.outage_periods} periods: the loop is broken; the "
            "reference follows the measured state until commands resume"
        )

    def _on_state_outage(self, msg: JointState) -> None:
        try:
            self._meas = joint_states_to_sample(msg)
        except DualStageError:
            return

    def _leave_outage(self) -> None:
        """Commands resumed: re-plan from the measured end point to the last target (before
        the first move: the plan is unchanged, rest at the start position)."""
        if not self._gate.opened:
            self.outage = False
            self._follow_measured(False)
            self.get_logger().info("commands resumed before the first move: still arming")
            return
        if self._stops.active:  # the controller answers again, a stop still latched: follow on
            return
        m = self._meas
        y, v = _end_state(m)
        t = self.now_s()
        if self.gen is None:
            traj = dataclasses.replace(self.cfg.trajectory, start_position_m=y, targets_m=())
            self.gen = self._generator(traj, t)
        self.outage = False
        self._latch_follow = False
        self._follow_measured(False)
        if self._hold_on_resume:  # the controller was stopped by a safe stop: hold, not move
            self._hold_measured(m)
            return
        gen = self.gen
        target = gen.final_target
        gen.restart_from(y, v, t)
        self.get_logger().info(
            f"commands resumed: re-planned from the measured end point {y:.9g} m to {target:.9g} m"
        )

    def _collect_diagnostics(self) -> list[Any]:
        rt = not self.lockstep
        health = NodeHealth(
            loop=self._stats.snapshot(time.monotonic_ns()),
            expected_rate_hz=self.cfg.control_rate_hz if rt else None,
            watchdog_trips=self.outages if rt else None,
            warnings=(
                ["controller not answering: reference follows the measured state"]
                if self.outage
                else []
            )
            + ([f"safe stop latched: {self._stops.summary()}"] if self._stops.active else []),
            extra={
                "mode": self.cfg.mode,
                "published": self.published,
                "goals_accepted": self.goals_accepted,
                "goals_refused": self.goals_refused,
                "goals_refused_travel": self.goals_refused_travel,
                "goals_refused_latched": self.goals_refused_latched,
                "safe_stops": self._stops.summary(),
                "travel_min_m": self.cfg.limits.travel.min_m,
                "travel_max_m": self.cfg.limits.travel.max_m,
                "final_target_m": self.gen.final_target if self.gen is not None else float("nan"),
                "started": self._gate.opened,
                "armed_clean_periods": self._arm.clean_run if self._arm is not None else 0,
            },
        )
        return [health_status(self.get_fully_qualified_name(), health)]

    def _veto_params(self, names: tuple[str, ...]) -> str | None:
        """A new plan (a trajectory parameter) is refused while a safe stop is latched, as a goal
        is."""
        plan = [n for n in names if n in _PLAN_PARAMS]
        if not self._stops.active or not plan:
            return None
        return (
            f"{', '.join(plan)} refused: safe stop latched ({self._stops.summary()}); "
            "reset it first"
        )

    def _on_params(self, cfg: TrajectoryNodeConfig, names: tuple[str, ...]) -> None:
        self.cfg = cfg
        t = self.now_s()
        start = self.gen.sample(t).position if self.gen is not None else None
        if start is None:
            return
        traj = dataclasses.replace(cfg.trajectory, start_position_m=start)
        self.gen = self._generator(traj, t)
        self.get_logger().info(f"parameters {', '.join(names)} changed: re-planned from {start} m")


def main(args: Sequence[str] | None = None) -> int:
    return run_nodes(NODE_NAME, lambda: [TrajectoryGenerator()], args)


if __name__ == "__main__":
    sys.exit(main())
