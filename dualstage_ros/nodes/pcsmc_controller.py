"""``pcsmc_controller`` node: the PCSMC controller of the core (``core.controller``) over ROS.

Subscribes ``joint_states`` (stage state) and ``reference``; publishes ``command``
(std_msgs/Float64MultiArray ``[u1, u2]``, label ``"u1,u2"``, plus the stamp of the state it
answers, see ``conversions``) and ``controller_state`` (``PCSMCController.INTERNAL_LABELS``).

Pairing (parameter ``loop_mode``; named so because ``mode`` is the core's ``dual|coarse_only``):

- ``lockstep``: state and reference are paired by stamp; ``PCSMCController.step`` runs once per
  stamp (whichever of the two arrives second triggers it). A state whose stamp was already
  answered re-publishes the cached command (the observer never steps twice); older stamps are
  ignored.
- ``realtime``: every state is answered at once, with the reference sample of the same stamp
  when there is one (the trajectory node publishes on the stage's sample grid, ahead of time),
  else with the reference received last propagated to the state's stamp (second order:
  ``r + v dt + a dt^2 / 2``, ``v + a dt``, ``a``, with ``|dt|`` at most 3 periods: a stale
  reference is held, not extrapolated); before any reference, a stage found at rest (end-point
  speed at most ``_HOLD_MAX_SPEED``, or no velocity measured) is held at its first measured end
  point (a drive in position hold: zero input let the simulator's disturbances move it 0.3 mm in
  the 45 ms a reference took to be discovered at start-up), and a moving one (a controller
  restarted mid-motion) gets zero input until the reference comes, as before (the trajectory
  then re-plans from where the stage is: holding a stage that coasts at speed would brake it
  against a point it has passed).
  The applied input echoed in ``joint_states.effort`` is handed to the observer, so a late
  command does not corrupt the perturbation estimate.

The first valid state calls ``controller.reset(y1, y2)``: the controller starts bumplessly from
where the stage is (the trajectory generator's ``start_from_measured`` does the same for the
reference). A malformed state (names, lengths, NaN) is answered with a zero command (when its
stamp is readable) and counted; the node never crashes on input. Velocity may be empty
(position-only hardware: the controller estimates it, ``velocity_source``).

Parameters: ``control_rate_hz``, ``nominal.*``, every ``flat_specs(ControllerConfig)`` name,
``loop_mode``, ``rt_priority``. The gains are checked against the discrete-time stability bound
at start-up and on every change (``on_unstable``: ``error`` refuses, ``warn`` logs loudly).
"""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from .. import qos
from ..conversions import (
    fill_command,
    fill_command_plan,
    fill_internals,
    joint_states_to_sample,
    make_command,
    make_internals,
    make_safe_stop,
    reference_from_msg,
)
from ..core.controller import (
    INTERNAL_LABELS,
    ControllerConfig,
    PCSMCController,
    StabilityReport,
    check_stability,
)
from ..core.errors import DualStageError
from ..core.limits import (
    FollowingErrorMonitor,
    LimitsConfig,
    LoopHealthMonitor,
    MonitorResult,
    stop_input,
)
from ..core.model import DualStageModel
from ..core.safety import MeasurementCheck, SampleCounter, Watchdog, check_measurement
from ..core.simulate import period_ns
from ..core.spec import from_flat
from ..core.trajectory import RefSample
from ..diagnostics import DiagnosticsPublisher, LoopStats, NodeHealth, health_status
from ..params import ParameterGuard, node_spec, prefixed_specs
from ._common import (
    MODES,
    LocalBus,
    common_specs,
    recorder_spec,
    run_nodes,
    set_rt_priority,
    steady_clock,
    wait_for_readers,
)

__all__ = ["ControllerNodeConfig", "PCSMCControllerNode", "main"]

NODE_NAME = "pcsmc_controller"
#: realtime: a reference sample is propagated over at most this many periods
_PROPAGATION_PERIODS = 3
#: a sample interval longer than this many periods restarts the controller (bumpless) instead
#: of propagating the observer over the gap
_MAX_GAP_PERIODS = 50


@dataclass(frozen=True)
class ControllerNodeConfig:
    control_rate_hz: float
    period_ns: int
    nominal: DualStageModel
    controller: ControllerConfig
    loop_mode: str
    rt_priority: int
    stability: StabilityReport
    warning: str
    watchdog_periods: int = 10
    wait_for_recorder: bool = False
    limits: LimitsConfig = field(default_factory=LimitsConfig)


#: realtime, before any reference: a stage this slow [m/s] is held where it is (module doc); 1 mm/s
#: brakes to rest within a few um
_HOLD_MAX_SPEED = 1e-3


def _specs() -> dict[str, Any]:
    specs = common_specs()
    del specs["mode"]
    specs["loop_mode"] = node_spec(
        "loop_mode",
        "lockstep",
        "lockstep: pair state and reference by stamp; realtime: answer every state at once "
        "(reference of the same stamp, else the newest one propagated)",
        choices=MODES,
    )
    specs.update(prefixed_specs(ControllerConfig))
    specs["watchdog_periods"] = node_spec(
        "watchdog_periods",
        10,
        "realtime: control periods without a valid joint_states before the command is zeroed",
        lo=1,
        hi=1000,
    )
    specs["wait_for_recorder"] = recorder_spec()
    return specs


def _build(v: Mapping[str, Any]) -> ControllerNodeConfig:
    nominal = from_flat(DualStageModel, v, "nominal.", strict=False)
    ctrl = from_flat(
        ControllerConfig, {k: v[k] for k in v if k in prefixed_specs(ControllerConfig)}
    )
    rate = float(v["control_rate_hz"])
    pns = period_ns(rate)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = check_stability(nominal, ctrl, pns * 1e-9)  # raises StabilityError on "error"
    text = "; ".join(str(w.message) for w in caught)
    return ControllerNodeConfig(
        rate,
        pns,
        nominal,
        ctrl,
        str(v["loop_mode"]),
        int(v["rt_priority"]),
        report,
        text,
        watchdog_periods=int(v["watchdog_periods"]),
        wait_for_recorder=bool(v["wait_for_recorder"]),
        limits=from_flat(LimitsConfig, v, "limits.", strict=False),
    )


def _applied(sample: Any) -> tuple[float, float] | None:
    """The input the stage applied over the last period (``joint_states.effort``), or ``None``
    when not reported (NaN)."""
    a = sample.applied
    if not (a[0] == a[0] and a[1] == a[1]):
        return None
    return (a[0], a[1])


def _refusal_reason(msg: JointState) -> str:
    """A bounded key for a malformed ``joint_states`` (``core.safety.check_measurement``)."""
    try:
        check = check_measurement(list(msg.name), msg.position, msg.velocity, 0, None)
    except (TypeError, ValueError):
        return "invalid joint_states"
    return check.value if check is not MeasurementCheck.OK else "invalid joint_states"


class PCSMCControllerNode(Node):
    """State + reference -> command over ``core.controller.PCSMCController`` (module doc)."""

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._bus = bus
        self.params = ParameterGuard(
            self,
            _specs(),
            _build,
            read_only=("control_rate_hz", "loop_mode", "rt_priority"),
            on_change=self._on_params,
        )
        cfg = self.params.config
        self.cfg = cfg
        self._report_stability(cfg)
        self.lockstep = cfg.loop_mode == "lockstep"
        set_rt_priority(self, cfg.rt_priority)
        self.ctrl = PCSMCController(cfg.nominal, cfg.controller, cfg.period_ns * 1e-9)
        self._started = False
        self._answered: int = -1  # stamp of the last state answered
        self._last_y = (0.0, 0.0)
        self._last_u = (0.0, 0.0)
        # lockstep pairing
        self._refs: dict[int, RefSample] = {}
        self._state_pending: Any = None  # StageSample waiting for its reference
        # realtime: newest reference (stamp_ns, sample)
        self._ref_stamp = 0
        self._ref: RefSample | None = None
        self._hold_ref: RefSample | None = None  # realtime, before any reference (module doc)
        self._hold_decided = False
        self.steps = 0
        self.republished = 0
        self.propagated = 0  # realtime: states answered with a propagated reference
        self._prop_limit_s = _PROPAGATION_PERIODS * cfg.period_ns * 1e-9
        self.refused: dict[str, int] = {}
        self._horizon = cfg.controller.horizon_periods
        self._cmd = make_command(self._horizon)
        self._last_stamp = -1  # stamp of the last state stepped (sample interval)
        self._state_msg = make_internals(INTERNAL_LABELS)
        self._pub_cmd = self.create_publisher(Float64MultiArray, "command", qos.COMMAND)
        self._pub_state = self.create_publisher(
            Float64MultiArray, "controller_state", qos.CONTROLLER_STATE
        )
        # composed: fed in-process by the stage / the trajectory node when they run here
        if bus is None or not bus.carries("joint_states"):
            self.create_subscription(JointState, "joint_states", self._on_state, qos.JOINT_STATES)
        else:
            bus.subscribe("joint_states", self._on_state)
        if bus is None or not bus.carries("reference"):
            self.create_subscription(JointState, "reference", self._on_reference, qos.REFERENCE)
        else:
            bus.subscribe("reference", self._on_reference)
        # safety (issue 5): measurement watchdog (realtime), sample accounting, /diagnostics
        self._wd = Watchdog(cfg.watchdog_periods, cfg.period_ns)
        self._samples = SampleCounter(cfg.period_ns)
        self._stats = LoopStats()
        self._saturated = 0
        self._held_zero = False  # the watchdog zeroed the command; next valid state resets
        self._readers_ok = False  # readers matched before the first command (_gate_readers)
        self._plan_filled = False  # the horizon command is filled for the next _publish
        self._refused_reported = 0
        if not self.lockstep:  # checked every half timeout: zero within 1.5x watchdog_periods
            check_ns = cfg.period_ns * max(1, cfg.watchdog_periods // 2)
            self.create_timer(check_ns * 1e-9, self._check_watchdog, clock=steady_clock())
        # safety envelope (issue 9): following-error and loop-health trips, latched; ~/reset
        self.following = FollowingErrorMonitor(cfg.limits.following_error)
        self.loop_health = LoopHealthMonitor(cfg.limits.loop_health)
        self.trip_reason = ""
        self.trips: dict[str, int] = {}
        self._prev_sample: Any = None
        self._hold_y1: float | None = None
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._pub_safe = self.create_publisher(DiagnosticStatus, "safe_stop", qos.SAFE_STOP)
        self._report_safe_stop()
        self._diag = DiagnosticsPublisher(self, self._collect_diagnostics)

    def _report_safe_stop(self) -> None:
        """Publish the latch's state on ``safe_stop`` (the reason, ``""`` when released)."""
        self._pub_safe.publish(make_safe_stop(self.get_fully_qualified_name(), self.trip_reason))

    # -- helpers ------------------------------------------------------------------------------
    def _send_cmd(self) -> None:
        """Publish the (refilled) command, and hand it to a stage in this process."""
        self._pub_cmd.publish(self._cmd)
        if self._bus is not None:
            self._bus.deliver("command", self._cmd)

    def _report_stability(self, cfg: ControllerNodeConfig) -> None:
        if cfg.warning:
            self.get_logger().error(cfg.warning)
        else:
            self.get_logger().info(f"stability: {cfg.stability.message}")

    def _refuse(self, reason: str, stamp: int | None) -> None:
        n = self.refused.get(reason, 0) + 1
        self.refused[reason] = n
        if n == 1 or n % 1000 == 0:
            self.get_logger().warning(f"joint_states refused ({reason}), x{n}: holding zero")
        if stamp is not None and stamp > self._answered:
            self._publish(0.0, 0.0, stamp, None)

    def _gate_readers(self) -> None:
        """Before the first command: wait until the stage (over DDS) and the recorder match."""
        self._readers_ok = True
        rec = int(self.cfg.wait_for_recorder)
        need = (0 if self._bus is not None and self._bus.carries("command") else 1) + rec
        if not (
            wait_for_readers(self._pub_cmd, need, 5.0)
            and wait_for_readers(self._pub_state, rec, 5.0)
        ):
            self.get_logger().warning("readers of command/controller_state not matched after 5 s")

    def _future_refs(self, stamp: int, ref: RefSample) -> list[RefSample]:
        """Reference samples of the periods after ``stamp``: those received for these stamps
        (realtime: the trajectory node publishes ``lead_periods`` ahead), a missing one
        propagated from the previous with its acceleration (``r + v dt + a dt^2 / 2``)."""
        pns = self.cfg.period_ns
        dt = pns * 1e-9
        refs = self._refs
        out: list[RefSample] = []
        prev = ref
        for j in range(1, self._horizon):
            r = refs.get(stamp + j * pns)
            if r is None:
                a = prev.acceleration
                r = RefSample(
                    prev.position + (prev.velocity + 0.5 * a * dt) * dt, prev.velocity + a * dt, a
                )
            out.append(r)
            prev = r
        return out

    def _publish_plan(self, pairs: Sequence[float], stamp: int) -> None:
        """Fill the horizon command; :meth:`_publish` then sends it (``_plan_filled``)."""
        fill_command_plan(self._cmd, pairs, stamp)
        self._plan_filled = True

    def _publish(self, u1: float, u2: float, stamp: int, internals: Sequence[float] | None) -> None:
        if not self._readers_ok:
            self._gate_readers()
        if self._plan_filled:
            self._plan_filled = False
        else:
            fill_command(self._cmd, u1, u2, stamp)
        self._send_cmd()
        self._answered = stamp
        self._last_u = (u1, u2)
        if internals is not None:
            fill_internals(self._state_msg, internals)
            self._pub_state.publish(self._state_msg)

    def _step(self, sample: Any, ref: RefSample, applied: tuple[float, float] | None) -> None:
        y1, y2 = sample.positions
        vel = sample.velocities
        t_in = time.monotonic_ns()
        if self._supervise(sample, ref):
            return
        if self._held_zero:  # measurements resumed after the watchdog: bumpless restart
            self._held_zero = False
            self._started = False
            applied = None
        stamp = sample.stamp_ns
        pns = self.cfg.period_ns
        # the real sample interval in periods (the stamps say when each sample was taken)
        periods = 1
        if self._started and self._last_stamp >= 0:
            periods = max(1, (stamp - self._last_stamp + pns // 2) // pns)
            if periods > _MAX_GAP_PERIODS:  # an outage, not a late tick: restart there
                self._started = False
                periods = 1
        if not self._started:
            self.ctrl.reset(y1, y2)
            self._started = True
            applied = None
        try:
            if vel is None:
                out = self.ctrl.step(y1, y2, None, None, ref, applied, periods=periods)
            else:
                out = self.ctrl.step(y1, y2, vel[0], vel[1], ref, applied, periods=periods)
        except DualStageError as exc:  # e.g. velocity required but absent
            self._refuse(str(exc), stamp)
            return
        self._last_stamp = stamp
        self._last_y = (y1, y2)
        self.steps += 1
        u = out.u
        if self._horizon > 1:
            self._publish_plan(self.ctrl.plan(self._future_refs(stamp, ref)), stamp)
        self._publish(u[0], u[1], stamp, out.internals)
        t_out = time.monotonic_ns()
        self._wd.feed(t_out)
        self._stats.tick(t_out)
        self._stats.latency(t_out - t_in)
        if abs(u[0]) >= 1.0 or abs(u[1]) >= 1.0:
            self._saturated += 1
        if not self.lockstep:
            # loop health: a step longer than a period is an overrun (lost states and late
            # answers are the stage's to count: its ticks see them)
            bad = t_out - t_in > self.cfg.period_ns
            if self.loop_health.update(bad) is MonitorResult.TRIPPED:
                self._trip("loop_health", self.loop_health.reason)

    # -- safety envelope (issue 9) ----------------------------------------------------------
    def _supervise(self, sample: Any, ref: RefSample) -> bool:
        """Following-error check of a state; True when a safe stop is latched: the state is
        answered with the stop input of ``limits.stop`` (quick stop: brake the coarse stage,
        hold the fine stage at neutral; or zero), the controller restarts after ``~/reset``."""
        y1, y2 = sample.positions
        stamp = sample.stamp_ns
        moving = ref.velocity != 0.0 or ref.acceleration != 0.0
        res = self.following.update(stamp, ref.position - (y1 + y2), moving, ref.position - y1)
        if res is MonitorResult.TRIPPED:
            self._trip("following_error", self.following.reason)
        prev, self._prev_sample = self._prev_sample, sample
        if not self.trip_reason:
            return False
        vel = sample.velocities
        if vel is None:  # position-only: velocities from the last two states
            dt = (stamp - prev.stamp_ns) * 1e-9 if prev is not None else 0.0
            if dt <= 0.0:
                vel = (0.0, 0.0)
            else:
                vel = ((y1 - prev.positions[0]) / dt, (y2 - prev.positions[1]) / dt)
        if self._hold_y1 is None:  # hold the coarse stage where the stop began
            self._hold_y1 = y1
        u1, u2 = stop_input(self.cfg.limits.stop, vel[0], y2, vel[1], 1.0, y1 - self._hold_y1)
        self._publish(u1, u2, stamp, None)
        return True

    def _trip(self, kind: str, reason: str) -> None:
        """Latch a safe stop: zero commands from now on, ERROR on /diagnostics."""
        if self.trip_reason:
            return
        self.trip_reason = reason
        self._hold_y1 = None
        self.trips[kind] = self.trips.get(kind, 0) + 1
        self._started = False  # bumpless restart from the measured state after ~/reset
        fill_command(self._cmd, 0.0, 0.0, max(self._answered, 0))
        self._send_cmd()
        self._last_u = (0.0, 0.0)
        self.get_logger().error(f"SAFE STOP ({kind}): {reason}; zero command until ~/reset")
        self._report_safe_stop()

    def _on_reset(self, request: Any, response: Any) -> Any:
        """``~/reset``: release a following-error / loop-health stop once its cause is gone."""
        if not self.trip_reason:
            response.success = True
            response.message = "no safe stop latched"
            return response
        why = None
        if self.following.latched:
            why = self.following.reset()
        if why is None and self.loop_health.latched:
            why = self.loop_health.reset()
        if why is not None:
            self.get_logger().warning(f"~/reset refused: {why}")
            response.success = False
            response.message = f"reset refused: cause persists: {why}"
            return response
        self.get_logger().warning(f"safe stop released by ~/reset ({self.trip_reason})")
        self.trip_reason = ""
        self._report_safe_stop()
        response.success = True
        response.message = "safe stop released"
        return response

    # -- callbacks ----------------------------------------------------------------------------
    def _on_state(self, msg: JointState) -> None:
        st = msg.header.stamp
        stamp = st.sec * 1_000_000_000 + st.nanosec
        if stamp == self._answered:  # lockstep re-publish of an answered state
            self._send_cmd()
            self.republished += 1
            return
        if stamp < self._answered:
            self._refuse("non-monotonic stamp", None)
            return
        try:
            sample = joint_states_to_sample(msg)
        except DualStageError:
            self._refuse(_refusal_reason(msg), stamp)
            return
        if not self.lockstep:
            self._samples.update(stamp)
        if self.lockstep:
            ref = self._refs.pop(stamp, None)
            if ref is None:
                self._state_pending = sample
                return
            self._state_pending = None
            self._step(sample, ref, _applied(sample) if self._started else None)
            if self._refs:
                self._refs = {k: r for k, r in self._refs.items() if k > stamp}
            return
        refs = self._refs
        ref = refs.pop(stamp, None) if refs else None
        if ref is None:  # no sample for this very time: propagate the newest one
            r = self._ref
            if r is None:  # before any reference (module doc)
                if not self._hold_decided:  # on the first state: at rest, or moving
                    self._hold_decided = True
                    y1, y2 = sample.positions
                    vel = sample.velocities
                    if vel is None or abs(vel[0] + vel[1]) <= _HOLD_MAX_SPEED:
                        self._hold_ref = RefSample(y1 + y2, 0.0, 0.0)
                if self._hold_ref is None:  # found moving: zero until the reference
                    self._publish(0.0, 0.0, stamp, None)
                    return
                self._step(sample, self._hold_ref, _applied(sample) if self._started else None)
                return
            # bounded: a stale reference (trajectory node stalled or gone) is held, never
            # extrapolated far (a bang-bang acceleration would run the stage away)
            dt = (stamp - self._ref_stamp) * 1e-9
            lim = self._prop_limit_s
            dt = lim if dt > lim else (-lim if dt < -lim else dt)
            acc = r.acceleration
            ref = RefSample(
                r.position + (r.velocity + 0.5 * acc * dt) * dt, r.velocity + acc * dt, acc
            )
            self.propagated += 1
        if len(refs) > 8:
            for k in [k for k in refs if k < stamp]:
                del refs[k]
        self._step(sample, ref, _applied(sample) if self._started else None)

    def _on_reference(self, msg: JointState) -> None:
        try:
            stamp, ref = reference_from_msg(msg)
        except DualStageError as exc:
            n = self.refused.get("reference", 0) + 1
            self.refused["reference"] = n
            if n == 1 or n % 1000 == 0:
                self.get_logger().warning(f"reference refused: {exc}")
            return
        if not self.lockstep:
            # keep the samples by stamp (a state with that stamp uses its sample as is) and the
            # one received last (propagated to a state stamp without a sample; the last received,
            # not the latest stamped: a trajectory node that follows the measured state during a
            # loop outage publishes older stamps)
            self._ref_stamp = stamp
            self._ref = ref
            if stamp > self._answered:
                self._refs[stamp] = ref
                if len(self._refs) > 1000:
                    del self._refs[min(self._refs)]
            return
        if stamp <= self._answered:
            return
        pending = self._state_pending
        if pending is not None and pending.stamp_ns == stamp:
            self._state_pending = None
            self._step(pending, ref, _applied(pending) if self._started else None)
            return
        self._refs[stamp] = ref
        if len(self._refs) > 1000:  # bounded: drop the oldest
            del self._refs[min(self._refs)]

    # -- safety (issue 5) ----------------------------------------------------------------------
    def _check_watchdog(self) -> None:
        """Realtime: zero the command once no valid state came for ``watchdog_periods``."""
        if self._held_zero or not self._wd.armed:
            return
        if self._wd.expired(time.monotonic_ns()):
            self._held_zero = True
            fill_command(self._cmd, 0.0, 0.0, max(self._answered, 0))  # cached answer: zero
            self._send_cmd()
            self._last_u = (0.0, 0.0)
            self.get_logger().warning(
                f"no valid joint_states for {self.cfg.watchdog_periods} periods: command zeroed"
                f" (trip {self._wd.trips}); the next valid state restarts the controller there"
            )

    def _collect_diagnostics(self) -> list[Any]:
        total_refused = sum(self.refused.values())
        health = NodeHealth(
            loop=self._stats.snapshot(time.monotonic_ns()),
            expected_rate_hz=self.cfg.control_rate_hz,
            watchdog_trips=self._wd.trips,
            watchdog_expired=self._held_zero,
            estop=self.trip_reason,
            saturation_fraction=self._saturated / self.steps if self.steps else 0.0,
            refused=dict(self.refused),
            refused_in_window=total_refused - self._refused_reported,
            dropped_samples=self._samples.lost,
            extra={
                "steps": self.steps,
                "republished": self.republished,
                "out_of_order_samples": self._samples.out_of_order,
                "loop_mode": self.cfg.loop_mode,
                "following_error_max_m": self.following.max_abs_m,
                "coarse_following_error_max_m": self.following.max_coarse_m,
                "following_error_moving_m": self.following.config.moving_m,
                "following_error_rest_m": self.following.config.rest_m,
                "following_error_trips": self.trips.get("following_error", 0),
                "loop_health_trips": self.trips.get("loop_health", 0),
                "loop_health_fraction": self.loop_health.fraction,
            },
        )
        self._refused_reported = total_refused
        return [health_status(self.get_fully_qualified_name(), health)]

    def _on_params(self, cfg: ControllerNodeConfig, names: tuple[str, ...]) -> None:
        self._report_stability(cfg)
        if cfg.limits.following_error != self.following.config:
            old = self.following
            self.following = FollowingErrorMonitor(cfg.limits.following_error)
            self.following.latched, self.following.reason = old.latched, old.reason
        if cfg.limits.loop_health != self.loop_health.config:
            old_lh = self.loop_health
            self.loop_health = LoopHealthMonitor(cfg.limits.loop_health)
            self.loop_health.latched, self.loop_health.reason = old_lh.latched, old_lh.reason
        if cfg.watchdog_periods != self.cfg.watchdog_periods:
            self._wd = Watchdog(cfg.watchdog_periods, cfg.period_ns)
        self.cfg = cfg
        if cfg.controller.horizon_periods != self._horizon:
            self._horizon = cfg.controller.horizon_periods
            self._cmd = make_command(self._horizon)
        ctrl = PCSMCController(cfg.nominal, cfg.controller, cfg.period_ns * 1e-9)
        if self._started:
            ctrl.reset(self._last_y[0], self._last_y[1], self._last_u[0], self._last_u[1])
        self.ctrl = ctrl
        self.get_logger().info(f"parameters {', '.join(names)} changed: controller rebuilt")


def main(args: Sequence[str] | None = None) -> int:
    return run_nodes(NODE_NAME, lambda: [PCSMCControllerNode()], args)


if __name__ == "__main__":
    sys.exit(main())
