"""``stage_simulator`` node: a managed (lifecycle) host for a :class:`StageDriver`.

The host owns timing, command validation, the topic contract and the loop statistics; the
driver (parameter ``driver``: ``"sim"`` = :class:`SimulatedStage`, an entry point name in group
``dualstage_ros.drivers`` or ``"module:Class"``) only reads, writes, advances and stops. The
driver's ``parameter_specs()`` are declared as node parameters (``SimulatedStage``:
``flat_specs(PlantConfig)``, the ``stage_simulator`` section of the YAML).

Lifecycle: ``configure`` loads and configures the driver and creates the publishers;
``activate`` starts the loop; ``deactivate`` stops it and zeroes the output; ``cleanup`` closes
the driver; ``shutdown`` stops and closes. With ``autostart`` (default true) the node configures
and activates itself, so it also runs without a lifecycle manager.

``mode = lockstep`` (deterministic, DESIGN.md protocol): before step 0 the host waits until the
controller (a ``command`` publisher and a ``joint_states`` subscriber), the trajectory node (a
``reference`` publisher and a ``/clock`` subscriber) and, with ``wait_for_recorder``, a second
``joint_states`` subscriber exist. Step k: publish ``/clock`` = t_k and ``joint_states`` stamped
t_k = k * period_ns; on the ``command`` for t_k apply it for one period (``write`` +
``advance``), k += 1. No command within ``lockstep_timeout_s`` (wall) re-publishes step k.
``real_time_factor`` > 0 paces the steps (1 = sim time runs at wall-clock speed). The run ends
after the state of the last sample ``k = floor(duration_ns / period_ns)`` has been answered (the
offline simulator's sample count); ``duration_s = 0`` runs forever. With ``exit_when_done`` the
process exits 0 then.

``mode = realtime``: a steady wall-clock timer at ``control_rate_hz``. For a simulated driver each
tick integrates the last period with the newest valid command (ZOH over the period, as in
lockstep), then publishes the new state stamped with the wall clock (``time.time_ns()``). A tick
at which no command answered the previous state is a deadline miss (the newest command is kept);
state -> command latency is measured per command (the command echoes the state stamp). More
than ``watchdog_periods`` periods without a valid command hold zero input (also within a late
tick, from the period that passes the horizon's last pair by more than ``watchdog_periods``: never
that pair held open loop). A latched safe stop applies the quick stop of ``limits.stop``, computed
every simulated period from the drive's own state. Hardware drivers
(``simulated = False``) get each valid command written at once and are read at each tick.

``wait_for_move_start`` (the launcher sets it): the trajectory generator's ``move_start`` event
(transient-local) gates the run. Lockstep: step 0 waits for it (the trajectory's start gate holds
the whole loop). Realtime: the loop ticks from activation (the trajectory arms on it), and
``duration_s`` counts from the event's start stamp, so the run holds the whole move.

Commands that are NaN/inf, of the wrong length or beyond ``command_limit`` are refused (never
reach the driver): the stage holds zero input and counts the reason. Statistics are published
on ``/diagnostics``; at the end of the run (:meth:`StageSimulator.summary`, plus ``steps_per_s``
in lockstep and ``wall_s``) once on ``~/run_summary`` (diagnostic_msgs/DiagnosticStatus,
reliable, transient local: ``dualstage run`` reads its loop statistics from it) and logged.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from .. import qos
from ..conversions import (
    command_horizon,
    command_stamp_ns,
    fill_clock,
    fill_joint_states,
    make_clock,
    make_joint_states,
    make_run_summary,
    make_safe_stop,
    move_start_from_msg,
)
from ..core.errors import ConfigurationError, DualStageError
from ..core.limits import (
    LimitsConfig,
    LoopHealthMonitor,
    MonitorResult,
    TravelLimits,
    stop_input,
)
from ..core.safety import (
    CommandCheck,
    EStopLatch,
    SafetyConfig,
    Watchdog,
    check_command,
    clip_into_stop,
)
from ..core.simulate import period_ns
from ..core.spec import ParamSpec, flat_specs, from_flat
from ..core.timing import DelayConfig, InputSchedule
from ..diagnostics import DiagnosticsPublisher, LoopStats, NodeHealth, health_status
from ..drivers.base import DriverError, StageDriver, StageSample, load_driver
from ..params import ParameterGuard, _overrides, node_spec
from ._common import (
    LocalBus,
    common_specs,
    recorder_spec,
    run_nodes,
    set_rt_priority,
    steady_clock,
)

__all__ = ["LatencyHistogram", "StageHostConfig", "StageSimulator", "main"]

NODE_NAME = "stage_simulator"
_OK = CommandCheck.OK
#: realtime: a command answering a state older than this many periods is stale (not applied)
_RT_ACCEPT_PERIODS = 10


@dataclass(frozen=True)
class StageHostConfig:
    control_rate_hz: float
    period_ns: int
    mode: str
    driver: str
    lockstep_timeout_s: float
    real_time_factor: float
    duration_s: float
    exit_when_done: bool
    autostart: bool
    wait_for_recorder: bool
    wait_for_peers: bool
    rt_priority: int
    safety: SafetyConfig
    driver_params: Mapping[str, Any]
    wait_for_move_start: bool = False
    delay: DelayConfig = field(default_factory=DelayConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)


class LatencyHistogram:
    """Fixed-bin latency histogram (10 us bins up to 100 ms): bounded memory for long runs."""

    BIN_NS = 10_000
    BINS = 10_000

    def __init__(self) -> None:
        self.counts = [0] * (self.BINS + 1)
        self.n = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        i = ns // self.BIN_NS
        self.counts[i if i < self.BINS else self.BINS] += 1
        self.n += 1
        if ns > self.max_ns:
            self.max_ns = ns

    def percentile_ms(self, q: float) -> float:
        """Upper edge of the bin holding the ``q`` quantile [ms] (nan when empty)."""
        if self.n == 0:
            return float("nan")
        target = q * self.n
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= target and c:
                return (i + 1) * self.BIN_NS * 1e-6
        return self.max_ns * 1e-6


def host_specs() -> dict[str, ParamSpec]:
    specs = common_specs(with_nominal=False)
    specs["driver"] = node_spec(
        "driver",
        "sim",
        "stage driver: 'sim', an entry point name (dualstage_ros.drivers) or 'module:Class'",
    )
    specs["lockstep_timeout_s"] = node_spec(
        "lockstep_timeout_s",
        0.5,
        "lockstep: re-publish the current step when no command arrived within this wall time",
        unit="s",
        lo=0.001,
        hi=60.0,
    )
    specs["real_time_factor"] = node_spec(
        "real_time_factor",
        0.0,
        "lockstep pacing: sim time / wall time (0 = as fast as possible)",
        lo=0.0,
        hi=1000.0,
    )
    specs["duration_s"] = node_spec(
        "duration_s",
        0.0,
        "end the run after this sim time (0 = run forever)",
        unit="s",
        lo=0.0,
        hi=1e6,
    )
    specs["exit_when_done"] = node_spec(
        "exit_when_done", False, "exit the process (status 0) when the run has ended"
    )
    specs["autostart"] = node_spec(
        "autostart", True, "configure and activate at start-up (no lifecycle manager needed)"
    )
    specs["wait_for_recorder"] = recorder_spec()
    specs["wait_for_peers"] = node_spec(
        "wait_for_peers",
        True,
        "realtime: start ticking only once a controller and a trajectory node are present "
        "(lockstep always waits)",
    )
    specs["wait_for_move_start"] = node_spec(
        "wait_for_move_start",
        False,
        "the trajectory's move_start event gates the run: lockstep holds step 0 until it, "
        "realtime counts duration_s from its start stamp",
    )
    specs.update(flat_specs(SafetyConfig))
    specs.update(flat_specs(DelayConfig, "delay."))  # the delay model (core.timing)
    return specs


class StageSimulator(LifecycleNode):
    """Lifecycle host of a stage driver (module doc)."""

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._bus = bus
        hspecs = host_specs()
        spec_text = str(_overrides(self).get("driver", "sim"))
        self.driver_cls: type[StageDriver] = load_driver(spec_text)
        dspecs = self.driver_cls.parameter_specs()
        clash = sorted(set(dspecs) & set(hspecs))
        if clash:
            raise ConfigurationError(
                f"driver {spec_text!r} declares parameter(s) {', '.join(clash)} of the host"
            )
        specs = {**hspecs, **dspecs}
        dnames = tuple(dspecs)

        def build(v: Mapping[str, Any]) -> StageHostConfig:
            rate = float(v["control_rate_hz"])
            safety = SafetyConfig(
                watchdog_periods=int(v["watchdog_periods"]),
                command_limit=float(v["command_limit"]),
                stop_margin_m=float(v["stop_margin_m"]),
            )
            return StageHostConfig(
                rate,
                period_ns(rate),
                str(v["mode"]),
                str(v["driver"]),
                float(v["lockstep_timeout_s"]),
                float(v["real_time_factor"]),
                float(v["duration_s"]),
                bool(v["exit_when_done"]),
                bool(v["autostart"]),
                bool(v["wait_for_recorder"]),
                bool(v["wait_for_peers"]),
                int(v["rt_priority"]),
                safety,
                {k: v[k] for k in dnames},
                bool(v["wait_for_move_start"]),
                from_flat(DelayConfig, {k: v[k] for k in v if k.startswith("delay.")}, "delay."),
                from_flat(LimitsConfig, v, "limits.", strict=False),
            )

        self.params = ParameterGuard(
            self,
            specs,
            build,
            read_only=(
                "control_rate_hz",
                "mode",
                "driver",
                "rt_priority",
                *dnames,
                *flat_specs(DelayConfig, "delay."),
            ),
            on_change=self._on_params,
        )
        self.cfg: StageHostConfig = self.params.config
        if self.driver_cls.simulated:
            # validate the driver configuration now: a bad plant never reaches configure
            probe = self.driver_cls()
            try:
                probe.configure(self.cfg.driver_params, self.cfg.period_ns)
            finally:
                probe.close()
        set_rt_priority(self, self.cfg.rt_priority)
        self.driver: StageDriver | None = None
        self.done = False
        self.active = False
        self.lockstep = self.cfg.mode == "lockstep"
        self._pub_clock: Any = None
        self._pub_js: Any = None
        self._sub_cmd: Any = None
        self._timers: list[Any] = []
        self._diag: DiagnosticsPublisher | None = None
        self._bus_subscribed = False
        self._reset_counters()
        # emergency stop: std_srvs/Trigger services, available in every lifecycle state
        self.estop = EStopLatch()
        self.create_service(Trigger, "~/emergency_stop", self._on_emergency_stop)
        self.create_service(Trigger, "~/reset", self._on_estop_reset)
        # the latch's state on every change (transient-local): the trajectory's start gate and
        # goals wait for a reset (core.safety.SafeStops)
        self._pub_safe = self.create_publisher(DiagnosticStatus, "safe_stop", qos.SAFE_STOP)
        self._report_safe_stop()
        # end-of-run statistics (summary()), published once when the run is done
        self._pub_summary = self.create_publisher(
            DiagnosticStatus, "~/run_summary", qos.RUN_SUMMARY
        )
        self._stroke = fine_stroke_of(self.cfg.driver_params)
        # the trajectory's move start (stamp [ns] on the stage clock), see wait_for_move_start
        self.move_start_ns: int | None = None
        self.create_subscription(
            Float64MultiArray, "move_start", self._on_move_start, qos.MOVE_START
        )
        self._envelope(self.cfg)

    # -- counters ---------------------------------------------------------------------------
    def _reset_counters(self) -> None:
        self.k = 0
        self.steps = 0
        self.republished = 0
        self.stale_commands = 0
        self.refused: dict[str, int] = {}
        self.misses = 0
        self.overruns = 0
        self._idle = 0
        self._ready_checks = 0
        self._cmd_stamp = -1  # realtime: stamp of the newest command applied
        # the horizon rule with the delay model (core.timing): input of each period integrated
        self._sched = InputSchedule(self.cfg.delay.periods)
        self.ticks = 0
        self.latency = LatencyHistogram()
        self.stats = LoopStats()
        self.saturated = 0  # samples with an applied |u| at the bound
        self.sampled = 0
        self.stroke_use = 0.0  # max |y2| / fine stroke seen
        self.clipped = 0  # fine inputs into the end stop removed
        self.estop_ignored = 0  # commands ignored while the e-stop is latched
        self._u = (0.0, 0.0)
        self._waiting = False
        self._started = False
        self._sent_mono = 0
        self._pub_stamp = -1
        self._answered = -1
        self._wall0 = 0
        self._last_k = -1

    # -- lifecycle ----------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            drv = self.driver_cls()
            drv.configure(self.cfg.driver_params, self.cfg.period_ns)
        except DualStageError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.driver = drv
        self._sample = drv.read()
        self._js = make_joint_states(self._sample.velocities is not None)
        self._clock_msg = make_clock()
        self._pub_js = self.create_publisher(JointState, "joint_states", qos.JOINT_STATES)
        if self.lockstep:
            self._pub_clock = self.create_publisher(Clock, "/clock", qos.CLOCK)
        if self._bus is None or not self._bus.carries("command"):
            self._sub_cmd = self.create_subscription(
                Float64MultiArray, "command", self._on_command, qos.COMMAND
            )
        elif not self._bus_subscribed:  # composed: the controller in this process
            self._bus.subscribe("command", self._on_command)
            self._bus_subscribed = True
        self._watchdog = Watchdog(self.cfg.safety.watchdog_periods, self.cfg.period_ns)
        self._sample_wd = Watchdog(self.cfg.safety.watchdog_periods, self.cfg.period_ns)
        if self.cfg.duration_s > 0.0:
            self._last_k = round(self.cfg.duration_s * 1e9) // self.cfg.period_ns
        else:
            self._last_k = -1
        if self._diag is None:
            self._diag = DiagnosticsPublisher(self, self._collect_diagnostics)
        self.get_logger().info(
            f"configured: driver {drv.name!r}, {self.cfg.mode}, {self.cfg.control_rate_hz:g} Hz"
        )
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        clk = steady_clock()
        if self.lockstep:
            self._timers.append(self.create_timer(0.005, self._wait_for_peers, clock=clk))
        else:  # the tick timer runs from now on; it idles until the peers are there
            self._start_realtime()
        self.get_logger().info("activated")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self.get_logger().info("deactivated: output zeroed")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        self._reset_counters()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        return TransitionCallbackReturn.SUCCESS

    def autostart(self) -> None:
        """Configure and activate when the ``autostart`` parameter is true."""
        if not self.cfg.autostart:
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise DriverError(f"{NODE_NAME}: configure failed (see the log)")
        self.trigger_activate()

    def _stop_loop(self) -> None:
        self.active = False
        self._waiting = False
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = []
        if self.driver is not None:
            self.driver.stop()
            self._u = (0.0, 0.0)
        self._sched.clear()

    def _close(self) -> None:
        for ent, destroy in (
            (self._sub_cmd, self.destroy_subscription),
            (self._pub_js, self.destroy_publisher),
            (self._pub_clock, self.destroy_publisher),
        ):
            if ent is not None:
                destroy(ent)
        self._sub_cmd = self._pub_js = self._pub_clock = None
        if self.driver is not None:
            self.driver.stop()
            self.driver.close()
            self.driver = None

    # -- publishing ---------------------------------------------------------------------------
    def _send_js(self) -> None:
        """Publish the (refilled) state, and hand it to nodes in this process (composed)."""
        self._pub_js.publish(self._js)
        if self._bus is not None:
            self._bus.deliver("joint_states", self._js)

    def _send_clock(self) -> None:
        self._pub_clock.publish(self._clock_msg)
        if self._bus is not None:
            self._bus.deliver("/clock", self._clock_msg)

    # -- lockstep -------------------------------------------------------------------------
    def peers_ready(self) -> bool:
        """Controller, trajectory (and recorder) matched on the contract topics.

        ``joint_states`` readers: the controller, in realtime also the trajectory node (it takes
        its time origin from the first state), and the recorder with ``wait_for_recorder``;
        ``command``: a matched writer; ``reference``: a writer in the graph; lockstep: a
        ``/clock`` reader (the trajectory node). With ``wait_for_recorder`` also a second reader
        of ``reference`` and of ``command`` in the graph (the recorder records them too).
        """
        rec = int(self.cfg.wait_for_recorder)
        bus = self._bus
        ctrl_here = bus is not None and bus.carries("command")  # composed with the controller
        traj_here = bus is not None and bus.carries("reference")  # ... and the trajectory
        if ctrl_here and traj_here and not rec:
            return True
        # joint_states over DDS: a remote controller, the trajectory (realtime), the recorder
        need = (0 if ctrl_here else 1) + (0 if self.lockstep else 1) + rec
        if self.lockstep and not traj_here and self._pub_clock.get_subscription_count() < 1:
            return False
        if rec and (
            self.count_subscribers("reference") < 1 + (0 if ctrl_here else 1)
            or self.count_subscribers("command") < 1 + (0 if ctrl_here else 1)
        ):
            return False
        return (
            self._pub_js.get_subscription_count() >= need
            and (ctrl_here or self._sub_cmd.get_publisher_count() >= 1)
            and (traj_here or self.count_publishers("reference") >= 1)
        )

    def _wait_for_peers(self) -> None:
        if self._started or not self.active:
            return
        # ready on 4 consecutive checks (20 ms): the graph is seen a little before every
        # writer/reader pair has matched
        self._ready_checks = self._ready_checks + 1 if self.peers_ready() else 0
        if self._ready_checks < 4:
            return
        if self.cfg.wait_for_move_start and self.move_start_ns is None:
            return  # the trajectory's start gate holds step 0
        self._started = True
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = []
        clk = steady_clock()
        period = min(self.cfg.lockstep_timeout_s, 0.1)
        self._timers = [self.create_timer(period, self._check_timeout, clock=clk)]
        self.get_logger().info("peers matched: starting lockstep at step 0")
        self._wall0 = time.monotonic_ns()
        self._publish_step()

    def _publish_step(self) -> None:
        drv = self.driver
        assert drv is not None
        sample = drv.read()
        self._sample = sample
        stamp = sample.stamp_ns
        fill_clock(self._clock_msg, stamp)
        self._send_clock()
        fill_joint_states(self._js, sample)
        self._send_js()
        self._pub_stamp = stamp
        self._sent_mono = time.monotonic_ns()
        self._waiting = True
        self._account(sample)

    def _check_timeout(self) -> None:
        if not (self._waiting and self.active):
            return
        if time.monotonic_ns() - self._sent_mono > self.cfg.lockstep_timeout_s * 1e9:
            self.republished += 1
            if self.republished <= 3 or self.republished % 100 == 0:
                self.get_logger().warning(
                    f"no command for step {self.k} within {self.cfg.lockstep_timeout_s} s: "
                    f"re-publishing (x{self.republished})"
                )
            self._send_clock()
            self._send_js()
            self._sent_mono = time.monotonic_ns()

    # -- commands -------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        if not self.active:
            return
        stamp = command_stamp_ns(msg)
        data = msg.data
        pairs = command_horizon(msg)
        check = check_command(data, self.cfg.safety.command_limit, pairs)
        plan: Sequence[float]
        if check is _OK:
            plan = data
        else:
            self._refuse(check.value)
            plan = (0.0, 0.0)
        if self.lockstep:
            if not self._waiting or (stamp is not None and stamp != self._pub_stamp):
                self.stale_commands += 1
                return
            self._waiting = False
            drv = self.driver
            assert drv is not None
            # the input of period k: the horizon rule with the delay model (D = 0, H = 1: the
            # command itself)
            self._sched.push(self.k, plan)
            u1, u2 = self._sched.input_for(self.k)
            if self.estop.active:
                self.estop_ignored += 1
                u1, u2 = self._stop_input()  # the safe stop (quick stop or zero)
            elif u2 != 0.0 and self._stroke is not None:
                u2 = self._clip_fine(u2)
            drv.write(u1, u2)
            drv.advance(self.cfg.period_ns)
            k = self.k
            self.steps += 1
            if k == self._last_k:
                self._finish()
                return
            self.k = k + 1
            rtf = self.cfg.real_time_factor
            if rtf > 0.0:
                due = self._wall0 + (k + 1) * self.cfg.period_ns / rtf
                delay = (due - time.monotonic_ns()) * 1e-9
                if delay > 0.0:
                    time.sleep(delay)
            self._publish_step()
            return
        # realtime
        now = time.monotonic_ns()
        if stamp is not None and not (
            self._pub_stamp - _RT_ACCEPT_PERIODS * self.cfg.period_ns <= stamp <= self._pub_stamp
            and stamp >= self._cmd_stamp
        ):
            # answers no state of this run (another loop on the domain, a stale or reordered
            # sample): never applied
            self.stale_commands += 1
            return
        if stamp is not None:
            self._cmd_stamp = stamp
        if (stamp is None or stamp == self._pub_stamp) and self._answered != self._pub_stamp:
            self._answered = self._pub_stamp
            lat = now - self._sent_mono
            self.latency.add(lat)
            self.stats.latency(lat)
        if self.estop.active:
            self.estop_ignored += 1
            plan = self._stop_input()  # the safe stop (quick stop or zero)
        pns = self.cfg.period_ns
        # the period of the answered sample on the stage's grid (no stamp: the newest sample)
        k_cmd = self._rt_k if stamp is None else (stamp - self._epoch0 + pns // 2) // pns
        if check is _OK:
            self._watchdog.feed(now)
            self._sample_wd.feed(self._pub_stamp if stamp is None else stamp)
        self._sched.push(k_cmd, plan)
        self._u = (plan[0], plan[1])
        drv = self.driver
        if drv is not None and not drv.simulated:
            if self._stroke is not None and not self.estop.active:
                plan = self._clip_plan(plan)
            start = (stamp if stamp is not None else self._pub_stamp) + self._sched.delay * pns
            drv.write_horizon(plan, start, pns)

    def _refuse(self, reason: str) -> None:
        n = self.refused.get(reason, 0) + 1
        self.refused[reason] = n
        if n == 1 or n % 1000 == 0:
            self.get_logger().warning(f"command refused ({reason}), x{n}: holding zero input")

    # -- realtime ---------------------------------------------------------------------------
    def _start_realtime(self) -> None:
        self._wall0 = time.monotonic_ns()
        self._epoch0 = time.time_ns()
        self._rt_k = 0  # periods integrated (simulated drivers)
        self._timers.append(
            self.create_timer(self.cfg.period_ns * 1e-9, self._on_tick, clock=steady_clock())
        )

    def _on_tick(self) -> None:
        drv = self.driver
        if drv is None or not self.active:
            return
        if not self._started:
            self._idle += 1
            if self.cfg.wait_for_peers and (self._idle % 5 or not self.peers_ready()):
                return
            self._started = True
            self.get_logger().info("peers matched: starting the realtime loop")
        now = time.monotonic_ns()
        self.ticks += 1
        self.stats.tick(now)
        missed = self._pub_stamp >= 0 and self._answered != self._pub_stamp
        if missed:
            self.misses += 1
            self.stats.miss()
        expired = self._watchdog.expired(now) and self._pub_stamp >= 0
        pns = self.cfg.period_ns
        if drv.simulated:
            # the command is overdue when the newest valid one answers a sample more than
            # watchdog_periods before the last one published (the stage's own sample clock: a
            # late tick of the stage, which the controller could not answer, is not a broken
            # loop; past the horizon the last pair holds)
            outage = self._pub_stamp >= 0 and self._sample_wd.expired(self._pub_stamp)
            # simulated time follows the wall clock: a late tick integrates every period that
            # has passed, each with the input the horizon rule gives it (the newest command's
            # pair planned for that period, core.timing); each skipped period is an overrun
            if self._pub_stamp < 0:  # first tick: publish sample 0, time starts now
                self._wall0 = now
                self._epoch0 = time.time_ns()
            else:
                n = (now - self._wall0 + pns // 2) // pns - self._rt_k
                n = 1 if n < 1 else min(n, 1000)
                if n > 1:
                    self.overruns += n - 1
                # loop health: overrun periods count; a miss counts only while commands come
                # (no controller at all is an outage the watchdog handles)
                self._loop_health(n - 1 + int(missed and not outage), n)
                stop = self.estop.active  # latched (maybe just now): the safe-stop input
                # a latched quick stop brakes on the drive's own clock: every period from the
                # simulated drive's own sample (not the tick's, n periods old)
                brake = stop and self._stopping
                sched = self._sched
                wd_n = self.cfg.safety.watchdog_periods
                for j in range(n):
                    past = sched.past_horizon(self._rt_k + j) if n > 1 else None
                    if not (outage or stop) and past is not None and past > wd_n:
                        # a long tick: more than watchdog_periods past the horizon's last pair
                        # the command is overdue (as the watchdog says between ticks): zero,
                        # never that pair held open loop
                        outage = True
                    if brake:
                        s = drv.read()
                        u1, u2 = self._brake(s, self._brake_prev)
                        self._brake_prev = (s.stamp_ns, s.positions[0], s.positions[1])
                    elif stop or outage:
                        u1, u2 = 0.0, 0.0  # ~/emergency_stop (output off) or no command
                    else:
                        u1, u2 = sched.input_for(self._rt_k + j)
                        if u2 != 0.0 and self._stroke is not None:
                            u2 = self._clip_fine(u2)
                    drv.write(u1, u2)
                    drv.advance(pns)
                self._rt_k += n
        else:
            if self._pub_stamp >= 0:
                self._loop_health(int(missed and not expired), 1)
            if self.estop.active and self._stopping:
                drv.write(*self._stop_input())
            elif expired or self.estop.active:
                drv.stop()
        sample = drv.read()
        self._sample = sample
        # the sample time on the wall clock (epoch), as a hardware driver stamps it
        stamp = self._epoch0 + self._rt_k * pns if drv.simulated else sample.stamp_ns
        fill_joint_states(self._js, sample, stamp)
        self._sent_mono = time.monotonic_ns()
        self._send_js()
        self._pub_stamp = stamp
        self._account(sample)
        if self._last_k < 0:
            return
        if self.cfg.wait_for_move_start:  # duration_s from the move start (module doc)
            t0 = self.move_start_ns
            if t0 is not None and stamp >= t0 + self._last_k * pns:
                self._finish()
        elif (self._rt_k if drv.simulated else self.ticks) >= self._last_k:
            self._finish()

    def _on_move_start(self, msg: Float64MultiArray) -> None:
        try:
            stamp, _values = move_start_from_msg(msg)
        except DualStageError:
            return
        if self.move_start_ns is None:
            self.move_start_ns = stamp
            self.get_logger().info(f"move start at {stamp} ns (trajectory generator)")
            drv = self.driver
            shift = getattr(drv, "set_time_origin", None)
            if self.cfg.wait_for_move_start and not self.lockstep and callable(shift):
                # the simulated perturbations run on the move's time axis, as in lockstep
                shift(stamp - self._epoch0)

    # -- end --------------------------------------------------------------------------------
    def summary(self) -> dict[str, float]:
        """Run statistics (steps, deadline misses, latency percentiles, refused commands)."""
        out: dict[str, float] = {
            "steps": float(self.steps),
            "republished": float(self.republished),
            "stale_commands": float(self.stale_commands),
            "ticks": float(self.ticks),
            "deadline_misses": float(self.misses),
            "deadline_miss_fraction": self.misses / self.ticks if self.ticks else 0.0,
            "overruns": float(self.overruns),
            "latency_p50_ms": self.latency.percentile_ms(0.5),
            "latency_p99_ms": self.latency.percentile_ms(0.99),
            "latency_max_ms": self.latency.max_ns * 1e-6,
        }
        for reason, n in self.refused.items():
            out[f"refused.{reason}"] = float(n)
        return out

    def _finish(self) -> None:
        wall = (time.monotonic_ns() - self._wall0) * 1e-9 if self._wall0 else 0.0
        self._stop_loop()
        self.done = True
        # let every subscriber (the recorder) acknowledge the last samples before an exit; only
        # when there is a reader besides the controller (acks come with the writer's heartbeats:
        # this can take a good part of a second)
        if self._pub_js is not None and (
            self.cfg.wait_for_recorder or self._pub_js.get_subscription_count() > 1
        ):
            for pub in (self._pub_js, self._pub_clock):
                if pub is not None:
                    pub.wait_for_all_acked(Duration(seconds=2.0))
        s = self.summary()
        rate = self.steps / wall if self.lockstep and wall > 0 else None
        text = ", ".join(f"{k} {v:.6g}" for k, v in s.items())
        self.get_logger().info(
            f"run done ({self.cfg.mode}{f', {rate:.0f} steps/s' if rate else ''}): {text}"
        )
        if rate is not None:
            s["steps_per_s"] = rate
        s["wall_s"] = wall
        pub = self._pub_summary
        pub.publish(
            make_run_summary(
                self.get_fully_qualified_name(),
                f"run done ({self.cfg.mode})",
                s,
                self.cfg.driver,
            )
        )
        if pub.get_subscription_count() > 0:  # the launcher reads it right after the exit
            pub.wait_for_all_acked(Duration(seconds=2.0))

    # -- safety (issue 5) ----------------------------------------------------------------------
    def _account(self, sample: Any) -> None:
        """Saturation and fine-stroke statistics of a published sample; travel check (issue 9)."""
        y1, y2 = sample.positions
        if not self.travel.inside(y1, y2):
            self._travel_trip(y1, y2)
        prev = self._prev_meas
        if prev is not None and not self.estop.active:
            why = self.travel.check_speed(y1 - prev[1], (sample.stamp_ns - prev[0]) * 1e-9)
            if why:
                self._safe_stop("travel", why)
        self._prev_meas_old = prev
        self._prev_meas = (sample.stamp_ns, y1, y2)
        self.sampled += 1
        a = sample.applied
        if abs(a[0]) >= 1.0 or abs(a[1]) >= 1.0:
            self.saturated += 1
        if self._stroke is not None:
            use = abs(sample.positions[1]) / self._stroke
            if use > self.stroke_use:
                self.stroke_use = use

    def _clip_plan(self, plan: Sequence[float]) -> list[float]:
        """:meth:`_clip_fine` on the fine input of every pair of a horizon."""
        out = list(plan)
        for i in range(1, len(out), 2):
            if out[i] != 0.0:
                out[i] = self._clip_fine(out[i])
        return out

    def _clip_fine(self, u2: float) -> float:
        """Remove a fine input that pushes further into the end stop (``clip_into_stop``)."""
        assert self._stroke is not None
        y2 = self._sample.positions[1]
        out = clip_into_stop(u2, y2, self._stroke, self.cfg.safety.stop_margin_m)
        if out != u2:
            self.clipped += 1
        return out

    # -- safety envelope (issue 9, core.limits) --------------------------------------------
    def _envelope(self, cfg: StageHostConfig) -> None:
        """(Re)build the travel limits and the loop-health monitor of ``cfg.limits``."""
        self.travel = TravelLimits(cfg.limits.travel)
        old = getattr(self, "loop_health", None)
        if old is None or old.config != cfg.limits.loop_health:
            self.loop_health = LoopHealthMonitor(cfg.limits.loop_health)
            if old is not None and old.latched:  # a new window must prove the loop healthy
                self.loop_health.latched, self.loop_health.reason = True, old.reason
        if not hasattr(self, "trips"):
            self.trips: dict[str, int] = {}
            self._prev_meas: tuple[int, float, float] | None = None
            self._prev_meas_old: tuple[int, float, float] | None = None
            self._stopping = False  # the safe stop in progress is a quick stop (module doc)
            # coarse position [m] the quick stop holds (where the stop began)
            self._hold_y1: float | None = None
            # the simulated drive's previous sample while braking (its own stamp axis)
            self._brake_prev: tuple[int, float, float] | None = None

    def _stop_input(self) -> tuple[float, float]:
        """Input while latched: the quick stop of ``limits.stop`` (:meth:`_brake`) from the last
        sample, or zero (the ``~/emergency_stop`` service)."""
        if not self._stopping:
            return 0.0, 0.0
        return self._brake(self._sample, self._prev_meas_old)

    def _brake(self, s: StageSample, prev: tuple[int, float, float] | None) -> tuple[float, float]:
        """The quick stop of ``limits.stop`` from sample ``s``: brake the coarse stage and hold it
        at ``_hold_y1`` (where the stop began), the fine stage at neutral (core.limits.stop_input).
        ``prev`` = (stamp [ns], y1, y2) of the sample before, for position-only drivers."""
        vel = s.velocities
        if vel is None:  # position-only driver: velocities from the last two samples
            if prev is None or s.stamp_ns <= prev[0]:
                return 0.0, 0.0
            dt = (s.stamp_ns - prev[0]) * 1e-9
            vel = ((s.positions[0] - prev[1]) / dt, (s.positions[1] - prev[2]) / dt)
        hold = self._hold_y1
        err = None if hold is None else s.positions[0] - hold
        return stop_input(
            self.cfg.limits.stop, vel[0], s.positions[1], vel[1], self.cfg.safety.command_limit,
            hold_error_m=err if err is not None and math.isfinite(err) else None,
        )  # fmt: skip

    def _hold_at(self, y1: float | None) -> None:
        """The quick stop holds the coarse stage at ``y1`` [m] (None or NaN: velocity only)."""
        self._hold_y1 = y1 if y1 is not None and math.isfinite(y1) else None
        self._brake_prev = None

    def _safe_stop(self, kind: str, reason: str) -> None:
        """Latch the e-stop with ``reason``: zero input now (driver.stop), then the quick stop of
        ``limits.stop`` while latched (travel); counted per kind."""
        new = self.estop.trip(reason)
        self._u = (0.0, 0.0)
        if self.driver is not None:
            self.driver.stop()
        if new:
            # the drive's quick stop, on the stage's own clock and measurement (module doc); a
            # hardware drive whose loop broke (loop health) gets stop() only: its own quick stop
            drv = self.driver
            self._stopping = kind != "loop_health" or drv is None or drv.simulated
            # a travel or speed trip distrusts the measured position (a drifting encoder): the
            # brake acts on the velocity only; a broken loop's position is good: held there
            self._hold_at(
                self._sample.positions[0] if drv is not None and kind != "travel" else None
            )
            self.trips[kind] = self.trips.get(kind, 0) + 1
            self.get_logger().error(f"SAFE STOP ({kind}): {reason}; latched until ~/reset")
            self._report_safe_stop()

    def _report_safe_stop(self) -> None:
        """Publish the latch's state on ``safe_stop`` (the reason, ``""`` when released)."""
        self._pub_safe.publish(make_safe_stop(self.get_fully_qualified_name(), self.estop.reason))

    def _travel_trip(self, y1: float, y2: float) -> None:
        res, which, value = self.travel.check_position(y1, y2)
        if not res.ok:
            self._safe_stop("travel", self.travel.reason(f"measured {which}", value, res))

    def _loop_health(self, bad: int, periods: int) -> None:
        """Realtime: one tick covering ``periods`` control periods, ``bad`` of them missed."""
        if self.loop_health.update(bad, periods) is MonitorResult.TRIPPED:
            self._safe_stop("loop_health", self.loop_health.reason)

    def _reset_refusal(self) -> str | None:
        """Why ``~/reset`` must not release the latch now (the cause persists), or None."""
        y1, y2 = self._sample.positions if self.driver is not None else (0.0, 0.0)
        res, which, value = self.travel.check_position(y1, y2)
        if not res.ok:
            return "cause persists: " + self.travel.reason(f"measured {which}", value, res)
        why = self.loop_health.reset()
        return None if why is None else "cause persists: " + why

    def _on_emergency_stop(self, request: Any, response: Any) -> Any:
        """``~/emergency_stop``: zero the output now and latch until ``~/reset``."""
        new = self.estop.trip("emergency_stop service")
        self._u = (0.0, 0.0)
        if self.driver is not None:
            self.driver.stop()
        if new:
            self.get_logger().error("EMERGENCY STOP: output zeroed, latched until ~/reset")
            self._report_safe_stop()
            response.message = "emergency stop latched: output zeroed"
        else:
            response.message = f"emergency stop already latched ({self.estop.reason})"
        response.success = True
        return response

    def _on_estop_reset(self, request: Any, response: Any) -> Any:
        """``~/reset``: release the emergency-stop latch (commands are applied again); refused
        with the reason while its cause persists (outside the travel, loop still unhealthy)."""
        why = self._reset_refusal() if self.estop.active else None
        if why is not None:
            self.get_logger().warning(f"~/reset refused: {why}")
            response.success = False
            response.message = f"reset refused: {why}"
            return response
        was = self.estop.reset()
        self._stopping = False
        self._hold_y1 = None
        if was:
            self.get_logger().warning("emergency stop released by ~/reset")
            self._report_safe_stop()
        response.success = True
        response.message = "emergency stop released" if was else "emergency stop was not latched"
        return response

    def _collect_diagnostics(self) -> list[Any]:
        now = time.monotonic_ns()
        wd = self._watchdog
        health = NodeHealth(
            loop=self.stats.snapshot(now),
            expected_rate_hz=self.cfg.control_rate_hz,
            watchdog_trips=wd.trips,
            watchdog_expired=self.active and not self.lockstep and wd.armed and wd.expired(now),
            saturation_fraction=self.saturated / self.sampled if self.sampled else 0.0,
            stroke_use=self.stroke_use if self._stroke is not None else None,
            estop=self.estop.reason,
            refused=dict(self.refused),
            driver_status=self.driver.status() if self.driver is not None else {},
            extra={
                "steps": self.steps,
                "republished": self.republished,
                "clipped_into_stop": self.clipped,
                "estop_ignored": self.estop_ignored,
                "travel_min_m": self.travel.min_m,
                "travel_max_m": self.travel.max_m,
                "travel_trips": self.trips.get("travel", 0),
                "loop_health_trips": self.trips.get("loop_health", 0),
                "loop_health_fraction": self.loop_health.fraction,
                "loop_health_max_fraction": self.loop_health.config.max_fraction,
            },
        )
        return [health_status(self.get_fully_qualified_name(), health)]

    def _on_params(self, cfg: StageHostConfig, names: tuple[str, ...]) -> None:
        self.cfg = cfg
        self._envelope(cfg)
        if self.driver is not None:
            self._watchdog = Watchdog(cfg.safety.watchdog_periods, cfg.period_ns)
            self._sample_wd = Watchdog(cfg.safety.watchdog_periods, cfg.period_ns)
        if cfg.duration_s > 0.0:
            self._last_k = round(cfg.duration_s * 1e9) // cfg.period_ns
        else:
            self._last_k = -1
        self.get_logger().info(f"parameters {', '.join(names)} changed")


def fine_stroke_of(driver_params: Mapping[str, Any]) -> float | None:
    """The fine-stage stroke [m] from a driver parameter named ``fine_stroke_m`` (or
    ``<prefix>.fine_stroke_m``); ``None`` when the driver has none (no end-stop clipping)."""
    for name, value in driver_params.items():
        if name == "fine_stroke_m" or name.endswith(".fine_stroke_m"):
            try:
                stroke = float(value)
            except (TypeError, ValueError):
                continue
            if stroke > 0.0:
                return stroke
    return None


def main(args: Sequence[str] | None = None) -> int:
    holder: list[StageSimulator] = []

    def factory() -> list[StageSimulator]:
        node = StageSimulator()
        holder.append(node)
        node.autostart()
        return [node]

    def done() -> bool:
        return bool(holder) and holder[0].done and holder[0].cfg.exit_when_done

    return run_nodes(NODE_NAME, factory, args, done=done)


if __name__ == "__main__":
    sys.exit(main())
