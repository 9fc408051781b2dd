"""``dualstage run``: the nodes over ROS 2 as separate processes, recorded, reported.

Examples::

    dualstage run                              # the paper's 5 mm move, lockstep, table + plots
    dualstage run --json --out /tmp/r1         # one JSON object (the keys of `dualstage simulate`)
    dualstage run --compose                    # the three nodes in one process
    dualstage run --mode realtime              # 1 kHz, realtime_1khz.yaml, stage+controller
    dualstage run --mode realtime --rate 500   # realtime_500hz.yaml, three processes
    dualstage run --mode realtime --layout separate   # three processes at 1 kHz (warned)
    dualstage run --mode realtime --rate 500   # wall-clock stage at 500 Hz
    dualstage run --target 0.005 --target 0    # queued moves

What it does (see docs/launcher.md):

1. loads the configuration (``--config``; default the package's ``config/dualstage.yaml``, in
   realtime ``config/realtime_1khz.yaml`` at 1 kHz and above, else ``realtime_500hz.yaml``),
   applies the options, chooses the layout (``--layout``; realtime default: the recommended one,
   ``core.layouts``; a rate the layout does not hold is warned, far beyond it refused), and
   writes the run's parameter file ``<out>/run.yaml`` (every value
   explicit, plus the node-only parameters of the run: mode, duration, ``exit_when_done``);
2. leases an isolated ROS domain (``--domain-id`` or a free one) and builds the ROS environment
   of the children (:mod:`dualstage_ros.rosenv`): nothing needs to be sourced or activated;
3. starts the bag recorder (unless ``--no-bag``) and the three nodes, each
   ``python -m dualstage_ros.nodes.<name> --ros-args --params-file <out>/run.yaml`` in its own
   process group, output to ``<out>/logs/<name>.log`` (``--layout all`` / ``--compose``: one
   ``dualstage_ros.nodes.composed`` process; ``stage+controller``: ``composed --nodes
   stage+controller`` and the trajectory generator apart);
4. waits until the recorder subscribes to the contract topics, then drives the stage's lifecycle
   (``configure``, ``activate``) through ``lifecycle_msgs/srv/ChangeState`` from an in-process
   node, and shows progress (sim time / duration, move i/n) from the stage's ``/diagnostics``;
5. when the stage is done (it exits 0, ``exit_when_done``), stops the other processes (SIGINT,
   SIGTERM, SIGKILL ladder; the recorder last so that it finalizes the bag), computes the metrics
   from the bag (``bag.load_run`` + ``core.metrics.compute_metrics``), writes the plots, prints the
   summary and writes ``<out>/metrics.json`` and ``<out>/stats.json`` (loop timing, CPU).

Ctrl-C (or SIGTERM/SIGHUP to the launcher) deactivates and shuts the stage down, stops every
child and exits 130; a child that dies makes it exit 1 naming the child with the tail of its log.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..core.errors import ConfigurationError, DualStageError
from ..launcher import (
    Child,
    ChildFailedError,
    Supervisor,
    Terminated,
    handle_termination_signals,
    python_module_argv,
    signals_deferred,
)

__all__ = ["RunPlan", "build_plan", "register", "run"]

NODES = ("trajectory_generator", "pcsmc_controller", "stage_simulator")
RECORDER = "bag_recorder"
COMPOSED = "dualstage_composed"
STAGE = "stage_simulator"
LIVE = "live_view"
DRAIN_S = 0.5  # after the stage is done, before the other nodes are stopped [s]


def register(subparsers: Any) -> None:
    """Add the ``run`` parser (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "run",
        help="run the nodes over ROS 2 (lockstep/realtime, composed), record a bag, report",
        description="Start the trajectory generator, PCSMC controller and simulated stage as "
        "separate ROS 2 processes on an isolated domain, record an MCAP bag, print the metrics "
        "(the keys of `dualstage simulate`) and write plots.",
    )
    p.add_argument("--config", metavar="FILE", help="parameter YAML (default: the package's)")
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: deterministic over /clock (default); realtime: wall-clock stage timer",
    )
    p.add_argument(
        "--compose",
        action="store_true",
        help="run the three nodes in one process (composition; = --layout all)",
    )
    p.add_argument(
        "--layout",
        choices=("separate", "stage+controller", "all"),
        help="which nodes share a process (default: lockstep separate; realtime the "
        "recommended layout for the rate: stage+controller at 1 kHz and above)",
    )
    p.add_argument(
        "--target",
        metavar="METRES",
        type=float,
        nargs="+",
        action="extend",
        help="target position(s) [m] (a queue; default: the config's targets_m)",
    )
    p.add_argument("--rate", metavar="HZ", type=float, help="override control_rate_hz")
    p.add_argument(
        "--delay-periods",
        metavar="N",
        type=int,
        help="stage delay model: the answer to sample k drives period k + N "
        "(override stage_simulator delay.periods; lockstep predicts a drive that latches late)",
    )
    p.add_argument(
        "--duration",
        metavar="S",
        type=float,
        help="sim time to run [s] (default: the config's, 0 = end of the moves + tail_s)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    p.add_argument("--out", metavar="DIR", help="output directory (default runs/<timestamp>)")
    bag = p.add_mutually_exclusive_group()
    bag.add_argument("--bag", metavar="DIR", help="bag directory (default <out>/bag)")
    bag.add_argument("--no-bag", action="store_true", help="do not record (no metrics, no plots)")
    p.add_argument("--domain-id", metavar="N", type=int, help="ROS_DOMAIN_ID (default: a free one)")
    p.add_argument(
        "--timeout",
        metavar="S",
        type=float,
        default=0.0,
        help="wall-clock limit of the run [s] (default: none); exceeded = failure",
    )
    p.add_argument(
        "--rt-priority",
        metavar="N",
        type=int,
        default=0,
        help="SCHED_FIFO priority 1-99 of the node processes where permitted (default 0: off)",
    )
    p.add_argument(
        "--start-when-subscribed",
        metavar="TOPICS",
        default="",
        help="hold the first move until subscribers other than the loop's nodes are matched: "
        "'topic[:count],...' (e.g. 'joint_states,reference,command' for a ros2 bag record)",
    )
    p.add_argument(
        "--wait-for-start",
        action="store_true",
        help="hold the first move until /trajectory_generator/start (std_srvs/Trigger) is called",
    )
    p.add_argument(
        "--arm-periods",
        metavar="N",
        type=int,
        help="realtime: clean consecutive periods before the first move (default: the node's 200)",
    )
    p.add_argument(
        "--allow-rate",
        action="store_true",
        help="realtime: run a rate far beyond what the layout holds (warned instead of refused)",
    )
    p.add_argument(
        "--live",
        metavar="PORT",
        type=int,
        nargs="?",
        const=8765,
        help="serve the loop to Foxglove (live_view node, ws://127.0.0.1:PORT, default 8765)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


# -- the plan ------------------------------------------------------------------------------------


@dataclasses.dataclass
class RunPlan:
    """Everything a run needs before any process starts."""

    cfg: Any  # SimConfig (options applied)
    mode: str
    compose: bool  # any nodes composed (layout != separate)
    duration_s: float  # sim time the stage runs
    move_starts_s: tuple[float, ...]  # start time of each planned move (progress)
    out_dir: Path
    bag_dir: Path | None
    params_file: Path
    config_file: Path  # the SimConfig of the run (dump_yaml), stored in the bag
    ready_file: Path  # written by the recorder once it is subscribed
    children: dict[str, list[str]]  # name -> argv, in start order
    rt_priority: int = 0  # SCHED_FIFO priority of the nodes (0 = normal scheduling)
    start_gate: dict[str, Any] = dataclasses.field(default_factory=dict)  # trajectory params
    layout: str = "separate"  # core.layouts.LAYOUTS
    #: node-only parameters of the configuration file (e.g. the trajectory's lead_periods)
    config_node_params: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    warnings: tuple[str, ...] = ()  # said at start (e.g. a rate the layout does not hold)
    live_port: int | None = None  # --live: the live_view node's port (started before activation)


def _resolved_duration(cfg: Any) -> tuple[float, tuple[float, ...]]:
    """Sim duration of the run (``SimConfig.duration_s`` or end of the moves + ``tail_s``) and
    the start time of each move."""
    from ..core.trajectory import ReferenceGenerator

    gen = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory, t0=0.0)
    starts = tuple(float(s.t_start) for s in gen.segments)
    from ..core.limits import check_work

    duration = float(cfg.duration_s) if cfg.duration_s > 0.0 else float(gen.end_time + cfg.tail_s)
    # bounded work: the bag, the metrics and the plots grow with the samples
    check_work(
        f"recorded run of {duration:.6g} s at {cfg.control_rate_hz:g} Hz",
        duration * cfg.control_rate_hz + 1,
        cfg.limits.max_recorded_samples,
    )
    return duration, starts


def _node_params(
    plan_mode: str,
    duration_s: float,
    bag_dir: Path | None,
    ready_file: Path | None = None,
    config_file: Path | None = None,
    rt_priority: int = 0,
    live_port: int | None = None,
    live_ready_file: Path | None = None,
    start_gate: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Node-only parameters of a run (beside the core values), by YAML key."""
    sim_time = plan_mode == "lockstep"
    params: dict[str, Any] = {
        # wait_for_recorder: every node waits for the recorder's readers before its first message
        "/**": {
            "mode": plan_mode,
            "rt_priority": rt_priority,
            "wait_for_recorder": bag_dir is not None,
        },
        # In lockstep the trajectory node and the controller are driven by /clock messages and
        # state stamps, never by their ROS clock; use_sim_time would add one more /clock reader
        # (rclpy's TimeSource) per node: ~30 % of the lockstep step rate. The recorder runs on
        # sim time (bag log time = sim time, as rosbag2 does with use_sim_time).
        "trajectory_generator": {"use_sim_time": False, **(start_gate or {})},
        # (the controller's ``mode`` is the core's dual|coarse_only: its loop mode is loop_mode)
        "pcsmc_controller": {"use_sim_time": False, "loop_mode": plan_mode},
        "stage_simulator": {
            "duration_s": duration_s,
            "exit_when_done": True,
            "autostart": False,
            # the trajectory's start gate holds step 0 (lockstep); realtime: duration_s
            # counts from the move start, so the arming does not shorten the run
            "wait_for_move_start": True,
        },
    }
    if bag_dir is not None:
        params["bag_recorder"] = {
            "use_sim_time": sim_time,
            "output": str(bag_dir),
            "ready_file": str(ready_file),
            "config_yaml_path": str(config_file),
        }
    if live_port is not None:
        params[LIVE] = {"port": live_port, "ready_file": str(live_ready_file or "")}
    return params


#: node-only parameters the run sets itself (a configuration file's value is not passed on)
_RUN_OWNED = frozenset(
    {
        "use_sim_time",
        "mode",
        "loop_mode",
        "rt_priority",
        "wait_for_recorder",
        "duration_s",
        "exit_when_done",
        "autostart",
        "wait_for_move_start",
    }
)


def config_node_params(path: Path) -> dict[str, dict[str, Any]]:
    """The node-only parameters of the configuration file at ``path`` (``NODE_ONLY_PARAMETERS``,
    e.g. ``trajectory_generator.lead_periods`` of ``realtime_1khz.yaml``), which the
    ``SimConfig`` does not hold, minus those the run sets itself."""
    from ..config import config_node_only

    out: dict[str, dict[str, Any]] = {}
    for node, values in config_node_only(path).items():
        picked = {k: v for k, v in values.items() if k not in _RUN_OWNED}
        if picked:
            out[node] = picked
    return out


def run_yaml(cfg: Any, node_params: dict[str, dict[str, Any]]) -> str:
    """The run's parameter file: every core value of ``cfg`` plus ``node_params``."""
    import yaml

    from ..config import sim_config_sections

    tree = sim_config_sections(cfg)
    for key, values in node_params.items():
        tree.setdefault(key, {"ros__parameters": {}})["ros__parameters"].update(values)
    text = yaml.safe_dump(tree, sort_keys=False, default_flow_style=False)
    return "# dualstage run: parameters of this run (generated)\n" + text


def apply_options(cfg: Any, args: argparse.Namespace) -> Any:
    """``cfg`` (SimConfig) with ``--target``, ``--rate`` and ``--duration`` applied (validated)."""
    from ..core.spec import replace_flat

    traj = cfg.trajectory
    if args.target:
        traj = replace_flat(traj, {"targets_m": [float(x) for x in args.target]})
    changes: dict[str, Any] = {"trajectory": traj}
    if args.rate is not None:
        changes["control_rate_hz"] = float(args.rate)
    if getattr(args, "delay_periods", None) is not None:
        changes["delay"] = replace_flat(cfg.delay, {"periods": int(args.delay_periods)})
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0.0):
            raise ConfigurationError(f"--duration = {args.duration}: expected a value > 0 [s]")
        changes["duration_s"] = float(args.duration)
    return dataclasses.replace(cfg, **changes)


def build_plan(args: argparse.Namespace) -> RunPlan:
    """Load and check the configuration, choose the output paths and the children's argv."""
    from ..config import default_config_path, load_sim_config
    from ..core.layouts import (
        LayoutCheck,
        check_realtime_layout,
        recommended_config,
        recommended_layout,
    )

    config = args.config
    if config is None:
        config = (
            default_config_path(recommended_config(args.rate or 1000.0))
            if args.mode == "realtime"
            else default_config_path()
        )
    cfg = apply_options(load_sim_config(config), args)
    extra_params = config_node_params(Path(config))
    layout = getattr(args, "layout", None)
    if getattr(args, "compose", False):
        if layout not in (None, "all"):
            raise ConfigurationError(f"--compose with --layout {layout}: give one of them")
        layout = "all"
    if layout is None:
        layout = recommended_layout(cfg.control_rate_hz) if args.mode == "realtime" else "separate"
    warnings: list[str] = []
    if args.mode == "realtime":
        verdict = check_realtime_layout(cfg.control_rate_hz, layout)
        if verdict.check is LayoutCheck.REFUSE and not getattr(args, "allow_rate", False):
            raise ConfigurationError(verdict.reason + " (--allow-rate to run it anyway)")
        if verdict.check is LayoutCheck.REFUSE:
            warnings.append(verdict.reason)
        if verdict.check is LayoutCheck.WARN:
            warnings.append(verdict.reason)
    rt = int(getattr(args, "rt_priority", 0) or 0)
    if not 0 <= rt <= 99:
        raise ConfigurationError(f"--rt-priority = {rt}: expected an integer in [0, 99]")
    duration, starts = _resolved_duration(cfg)
    from ..core.arming import parse_subscriber_list

    gate: dict[str, Any] = {}
    subs = str(getattr(args, "start_when_subscribed", "") or "")
    if subs:
        parse_subscriber_list(subs)  # a bad list is refused before anything starts
        gate["start_when_subscribed"] = subs
    if getattr(args, "wait_for_start", False):
        gate["wait_for_start"] = True
    arm = getattr(args, "arm_periods", None)
    if arm is not None:
        if not 0 <= arm <= 1_000_000:
            raise ConfigurationError(f"--arm-periods = {arm}: expected an integer in [0, 1000000]")
        gate["arm_periods"] = int(arm)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    out = out.resolve()
    bag_dir = None if args.no_bag else (Path(args.bag).resolve() if args.bag else out / "bag")
    params_file = out / "run.yaml"
    config_file = out / "config.yaml"
    ready_file = out / "logs" / f"{RECORDER}.ready"
    live = getattr(args, "live", None)
    if live is not None and not 0 <= live <= 65535:
        raise ConfigurationError(f"--live = {live}: expected a port in [0, 65535]")
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    children: dict[str, list[str]] = {}
    if bag_dir is not None:
        children[RECORDER] = python_module_argv(f"dualstage_ros.nodes.{RECORDER}", *ros_args)
    if layout == "all":
        children[COMPOSED] = python_module_argv("dualstage_ros.nodes.composed", *ros_args)
    elif layout == "stage+controller":
        children[NODES[0]] = python_module_argv(f"dualstage_ros.nodes.{NODES[0]}", *ros_args)
        children[COMPOSED] = python_module_argv(
            "dualstage_ros.nodes.composed", "--nodes", layout, *ros_args
        )
    else:
        for name in NODES:
            children[name] = python_module_argv(f"dualstage_ros.nodes.{name}", *ros_args)
    return RunPlan(
        cfg=cfg,
        mode=args.mode,
        compose=layout != "separate",
        duration_s=duration,
        move_starts_s=starts,
        out_dir=out,
        bag_dir=bag_dir,
        params_file=params_file,
        config_file=config_file,
        ready_file=ready_file,
        children=children,
        rt_priority=rt,
        start_gate=gate,
        layout=layout,
        warnings=tuple(warnings),
        config_node_params=extra_params,
        live_port=live,
    )


# -- the in-process ROS side ---------------------------------------------------------------------


class _Monitor:
    """In-process rclpy node of the launcher: lifecycle client of the stage, graph queries,
    ``/diagnostics`` listener (progress and loop statistics)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        from .. import qos as ros_qos

        self._rclpy = rclpy
        # the launcher handles SIGINT/SIGTERM itself (KeyboardInterrupt / Terminated)
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"dualstage_run_{os.getpid()}")
        self.executor = EventsExecutor()
        self.executor.add_node(self.node)
        self._change = self.node.create_client(ChangeState, f"/{STAGE}/change_state")
        self._get = self.node.create_client(GetState, f"/{STAGE}/get_state")
        self._ChangeState = ChangeState
        self._GetState = GetState
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE
        )
        self.stage_status: dict[str, str] = {}
        self.statuses: dict[str, dict[str, str]] = {}
        self.windows: list[dict[str, str]] = []  # every stage status received, in order
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos)
        # the stage's end-of-run statistics (published once, transient local)
        self.run_summary: dict[str, float] = {}
        self.node.create_subscription(
            DiagnosticStatus, f"/{STAGE}/run_summary", self._on_summary, ros_qos.RUN_SUMMARY
        )

    def _on_summary(self, msg: Any) -> None:
        from ..conversions import run_summary_values

        self.run_summary = run_summary_values(msg)

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            name = str(st.name).rstrip("/").split("/")[-1]
            self.statuses[name] = values
            if name.startswith(STAGE):
                self.stage_status = values
                self.windows.append(values)

    def progress_status(self) -> dict[str, str]:
        """The newest status that tells how far the run is: the stage's, or (while the stage's
        loop keeps its diagnostics timer from firing) the controller's (``ticks`` = states
        answered)."""
        stage = self.stage_status
        ctrl = self.statuses.get("pcsmc_controller", {})

        def count(d: dict[str, str]) -> float:
            try:
                return max(float(d.get("steps", 0) or 0), float(d.get("ticks", 0) or 0))
            except ValueError:
                return 0.0

        return stage if count(stage) >= count(ctrl) else ctrl

    def spin(self, timeout_s: float) -> None:
        # a Ctrl-C while rclpy runs a callback from C++ is raised after the spin, not inside
        with signals_deferred():
            self.executor.spin_once(timeout_sec=timeout_s)

    def service_ready(self) -> bool:
        return bool(self._change.service_is_ready() and self._get.service_is_ready())

    def call(self, client: Any, request: Any, timeout_s: float, tick: Callable[[], None]) -> Any:
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if time.monotonic() > deadline:
                client.remove_pending_request(future)
                return None
            self.spin(0.02)
            tick()
        return future.result()

    def get_state(self, tick: Callable[[], None], timeout_s: float = 5.0) -> str | None:
        res = self.call(self._get, self._GetState.Request(), timeout_s, tick)
        return None if res is None else str(res.current_state.label)

    def transition(
        self, transition_id: int, label: str, tick: Callable[[], None], timeout_s: float = 10.0
    ) -> None:
        """Request a lifecycle transition of the stage; raise if refused or unanswered."""
        req = self._ChangeState.Request()
        req.transition.id = transition_id
        req.transition.label = label
        res = self.call(self._change, req, timeout_s, tick)
        if res is None:
            raise DualStageError(f"{STAGE}: no answer to lifecycle transition '{label}'")
        if not res.success:
            raise DualStageError(f"{STAGE}: lifecycle transition '{label}' refused")

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown()


# -- running ---------------------------------------------------------------------------------------


class _Progress:
    """Progress line on stderr: sim time / duration, move i/n, wall time."""

    def __init__(self, plan: RunPlan, quiet: bool) -> None:
        self.plan = plan
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._last = 0.0
        self._shown = False
        self._prev = (0, 0.0)  # (steps, wall time) of the previous new status
        self._rate = "    -"

    def say(self, text: str) -> None:
        if self.quiet:
            return
        if self.tty and self._shown:
            sys.stderr.write("\n")
            self._shown = False
        print(f"[dualstage run] {text}", file=sys.stderr, flush=True)

    def update(self, status: dict[str, str]) -> None:
        if self.quiet or not status:
            return
        now = time.monotonic()
        if now - self._last < (0.25 if self.tty else 5.0):
            return
        self._last = now
        try:
            steps = int(float(status.get("steps", "0")))
            ticks = int(float(status.get("ticks", "0")))
        except ValueError:
            return
        k = max(steps, ticks)
        t = k * self.plan.cfg.dt
        moves = self.plan.move_starts_s
        move = sum(1 for s in moves if s <= t)
        k0, t0 = self._prev
        if k != k0:  # a new status (1 Hz): the step rate since the previous one
            if now > t0 and k > k0 > 0:
                self._rate = f"{(k - k0) / (now - t0):5.0f}"
            self._prev = (k, now)
        rate = self._rate
        line = (
            f"sim t = {min(t, self.plan.duration_s):7.3f} / {self.plan.duration_s:.3f} s"
            f"  move {move}/{len(moves)}  {rate} steps/s  wall {now - self.t0:6.1f} s"
        )
        if self.tty:
            sys.stderr.write("\r[dualstage run] " + line)
            sys.stderr.flush()
            self._shown = True
        else:
            print(f"[dualstage run] {line}", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.tty and self._shown and not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._shown = False


class _CpuMeter:
    """CPU seconds of each child (psutil), sampled while it runs (the last sample is kept)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.start: dict[str, float] = {}
        self.wall: dict[str, float] = {}

    def sample(self, children: list[Child]) -> None:
        import psutil

        now = time.monotonic()
        for c in children:
            try:
                t = psutil.Process(c.pid).cpu_times()
            except psutil.Error:
                continue
            self.seconds[c.name] = float(t.user + t.system)
            self.start.setdefault(c.name, c.started_at)
            self.wall[c.name] = now - c.started_at

    def percent(self) -> dict[str, float]:
        return {
            n: 100.0 * s / self.wall[n] for n, s in self.seconds.items() if self.wall.get(n, 0) > 0
        }


def _wait_until(
    what: str,
    cond: Callable[[], bool],
    timeout_s: float,
    mon: _Monitor,
    tick: Callable[[], None],
) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise DualStageError(f"timed out after {timeout_s:g} s waiting for {what}")
        mon.spin(0.05)
        tick()


def _loop_stats(
    mon: _Monitor, plan: RunPlan, cpu: _CpuMeter, active_s: float | None
) -> dict[str, Any]:
    """Loop timing of the run (the stage's end-of-run summary from ``~/run_summary``, its
    diagnostics windows) and the CPU use of each process [% of one core]."""
    summary = dict(mon.run_summary)

    def num(v: Any) -> float | None:
        try:
            x = float(v)
        except (TypeError, ValueError):
            return None
        return x if math.isfinite(x) else None

    windows = [w for w in mon.windows if "loop_rate_hz" in w]
    # steady windows only (the first and the last are partial)
    rates = [r for r in (num(w.get("loop_rate_hz")) for w in windows[1:-1]) if r is not None]
    steps = summary.get("steps") or summary.get("ticks")
    stats: dict[str, Any] = {
        "mode": plan.mode,
        "compose": plan.compose,
        "layout": plan.layout,
        "rt_priority": plan.rt_priority,
        "control_rate_hz": plan.cfg.control_rate_hz,
        "duration_s": plan.duration_s,
        "active_wall_s": active_s,
        "steps": steps,
        "steps_per_s": summary.get("steps_per_s"),
        "achieved_hz": (sum(rates) / len(rates)) if rates else None,
        "deadline_misses": summary.get("deadline_misses"),
        "deadline_miss_fraction": summary.get("deadline_miss_fraction"),
        "overruns": summary.get("overruns"),
        "latency_p50_ms": num(summary.get("latency_p50_ms")),
        "latency_p99_ms": num(summary.get("latency_p99_ms")),
        "latency_max_ms": num(summary.get("latency_max_ms")),
        "republished": summary.get("republished"),
        "cpu_percent": cpu.percent(),
        "stage_summary": {k: num(v) for k, v in summary.items()},
    }
    if plan.mode == "realtime" and stats["achieved_hz"] is None and steps and active_s:
        stats["achieved_hz"] = steps / active_s
    return stats


def execute(plan: RunPlan, domain_id: int | None, timeout_s: float, quiet: bool) -> dict[str, Any]:
    """Run the processes of ``plan`` to the end; returns the loop statistics.

    Raises :class:`ChildFailedError` if a child dies, ``KeyboardInterrupt`` / :class:`Terminated`
    on a signal (after every child is stopped), :class:`DualStageError` on a time-out.
    """
    from .. import rosenv

    lease = rosenv.lease_domain_id(domain_id)
    env = rosenv.apply_to_current_process(lease.domain_id)
    progress = _Progress(plan, quiet)
    progress.say(
        f"domain {lease.domain_id}, {plan.mode}, layout {plan.layout}, "
        f"{plan.cfg.control_rate_hz:g} Hz, {plan.duration_s:.3f} s sim time; out {plan.out_dir}"
    )
    cpu = _CpuMeter()
    wall: dict[str, float] = {}
    mon: _Monitor | None = None
    stage_name = COMPOSED if plan.compose else STAGE
    for text in plan.warnings:
        progress.say(f"warning: {text}")
    try:
        with Supervisor(plan.out_dir / "logs", env=env) as sup:
            for name, argv in plan.children.items():
                sup.start(name, argv)
            run_start = time.monotonic()

            def tick() -> None:
                sup.check()
                if timeout_s > 0 and time.monotonic() - run_start > timeout_s:
                    raise DualStageError(f"the run exceeded --timeout {timeout_s:g} s")

            with signals_deferred():  # a Ctrl-C in the middle of rclpy's import: raised after
                mon = _Monitor()
            try:
                if plan.bag_dir is not None:
                    _wait_until(
                        f"{RECORDER} to be ready ({plan.ready_file.name})",
                        plan.ready_file.exists,
                        60.0,
                        mon,
                        tick,
                    )
                    progress.say(f"{RECORDER} ready: {plan.bag_dir}")
                if plan.live_port is not None:  # beside the loop, its own process (docs/live.md)
                    _start_live(plan, sup, mon, tick, progress)
                _wait_until(
                    f"the lifecycle services of {STAGE}", mon.service_ready, 60.0, mon, tick
                )
                mon.transition(1, "configure", tick)  # TRANSITION_CONFIGURE
                sup[stage_name].expected_exit = True  # it exits 0 when done
                mon.transition(3, "activate", tick)  # TRANSITION_ACTIVATE
                active_start = time.monotonic()
                progress.say("stage active: running")
                children = list(sup)
                last_cpu = 0.0
                stage = sup[stage_name]
                while stage.alive():
                    mon.spin(0.1)
                    now = time.monotonic()
                    if now - last_cpu > 0.5:
                        cpu.sample(children)
                        last_cpu = now
                    progress.update(mon.progress_status())
                    tick()
                wall["active_s"] = time.monotonic() - active_start
                # drain the last diagnostics briefly
                for _ in range(3):
                    mon.spin(0.02)
                progress.done()
                sup.check()  # the stage's own exit status (0 = done)
                cpu.sample(children)
                # the nodes are idle now; give reliable retransmissions to the recorder a moment
                t_drain = time.monotonic() + DRAIN_S
                _wait_until("drain", lambda: time.monotonic() > t_drain, 5.0, mon, tick)
                # stop the rest: nodes first, the recorder last (it finalizes the bag)
                others = [c.name for c in sup if c.alive() and c.name != RECORDER]
                for name in others:
                    sup[name].expected_exit = True
                sup.stop_many(others)
                if RECORDER in sup.children:
                    sup[RECORDER].expected_exit = True
                    rc = sup.stop(RECORDER)
                    if rc not in (0, None) and rc != -2:
                        raise ChildFailedError(RECORDER, rc, sup[RECORDER].log_tail())
            except BaseException:
                progress.done()
                if mon is not None and isinstance(
                    sys.exc_info()[1], (KeyboardInterrupt, Terminated)
                ):
                    _stage_down(mon, sup, stage_name)
                raise
            return _loop_stats(mon, plan, cpu, wall.get("active_s"))
    finally:
        if mon is not None:
            mon.close()
        lease.release()


def _start_live(
    plan: RunPlan, sup: Supervisor, mon: _Monitor, tick: Callable[[], None], progress: _Progress
) -> None:
    """Start the live_view node and wait until it listens (before the stage is activated)."""
    ready = plan.out_dir / "logs" / f"{LIVE}.ready"
    argv = python_module_argv(
        f"dualstage_ros.nodes.{LIVE}", "--ros-args", "--params-file", str(plan.params_file)
    )
    sup.start(LIVE, argv)
    _wait_until(f"{LIVE} to listen ({ready.name})", ready.exists, 60.0, mon, tick)
    port = ready.read_text().strip()
    progress.say(f"{LIVE}: Foxglove -> Open connection -> ws://127.0.0.1:{port}")


def _stage_down(mon: _Monitor, sup: Supervisor, stage_name: str) -> None:
    """On an interruption: deactivate (zero output) and shut the stage down, best effort."""
    if stage_name not in sup.children or not sup[stage_name].alive():
        return

    def tick() -> None:
        return None

    try:
        state = mon.get_state(tick, timeout_s=1.0)
        if state == "active":
            mon.transition(4, "deactivate", tick, timeout_s=2.0)  # TRANSITION_DEACTIVATE
            state = "inactive"
        if state == "inactive":
            mon.transition(6, "shutdown", tick, timeout_s=2.0)  # TRANSITION_INACTIVE_SHUTDOWN
        elif state == "unconfigured":
            mon.transition(5, "shutdown", tick, timeout_s=2.0)  # UNCONFIGURED_SHUTDOWN
    except (DualStageError, KeyboardInterrupt, Terminated):
        pass


def report(plan: RunPlan) -> dict[str, Any] | None:
    """Metrics (``Metrics.to_dict()``) of the run's bag and its plots; None without a bag."""
    if plan.bag_dir is None:
        return None
    from ..bag import load_run
    from ..core.metrics import compute_metrics, loop_timing_metrics
    from ..plots import plot_run

    data = load_run(plan.bag_dir)
    metrics: dict[str, Any] = compute_metrics(data, plan.cfg.settle_tolerance_m).to_dict()
    # the loop's timing over the move, from the bag (the same numbers as `dualstage report`)
    metrics.update(loop_timing_metrics(data.info))
    from ..core.simulate import safety_report

    metrics.update(safety_report(plan.cfg, data))  # the same keys as `dualstage simulate`
    plot_run(data, plan.out_dir, title=_title(plan))
    return metrics


def _title(plan: RunPlan) -> str:
    targets = ", ".join(f"{x * 1e3:g} mm" for x in plan.cfg.trajectory.targets_m)
    layout = {"separate": "3 processes", "all": "composed"}.get(plan.layout, plan.layout)
    return (
        f"dualstage run: targets {targets} ({plan.mode}, {layout}, {plan.cfg.control_rate_hz:g} Hz)"
    )


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dualstage run``."""
    plan = build_plan(args)
    from ..config import dump_yaml

    plan.out_dir.mkdir(parents=True, exist_ok=True)
    if plan.bag_dir is not None and plan.bag_dir.exists():
        raise ConfigurationError(f"bag directory {plan.bag_dir} exists already: choose another")
    plan.ready_file.unlink(missing_ok=True)
    plan.config_file.write_text(dump_yaml(plan.cfg))
    node_params = _node_params(
        plan.mode,
        plan.duration_s,
        plan.bag_dir,
        plan.ready_file,
        plan.config_file,
        plan.rt_priority,
        plan.live_port,
        plan.out_dir / "logs" / f"{LIVE}.ready",
        start_gate=plan.start_gate,
    )
    (plan.out_dir / "logs" / f"{LIVE}.ready").unlink(missing_ok=True)
    for node, values in plan.config_node_params.items():  # the run's own values win
        section = node_params.setdefault(node, {})
        node_params[node] = {**values, **section}
    plan.params_file.write_text(run_yaml(plan.cfg, node_params))
    prefix = "dualstage run"
    try:
        with handle_termination_signals():
            stats = execute(plan, args.domain_id, args.timeout, args.quiet)
    except DualStageError as exc:  # a child died, time-out, lifecycle refusal; all stopped
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        print(f"{prefix}: logs in {plan.out_dir / 'logs'}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Terminated):
        # every child is stopped; a late second Ctrl-C must not kill the exiting launcher
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        print(
            f"{prefix}: interrupted; every process stopped (logs in {plan.out_dir})",
            file=sys.stderr,
        )
        return 130
    (plan.out_dir / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    metrics = report(plan)
    if metrics is not None:
        (plan.out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if args.json:
        print(json.dumps(metrics if metrics is not None else {}, allow_nan=False))
    else:
        from .simulate import format_table

        if metrics is not None:
            print(format_table(metrics, _title(plan)))
        _print_stats(stats)
        print(f"  output: {plan.out_dir}")
    sys.stdout.flush()
    return 0


def _print_stats(stats: dict[str, Any]) -> None:
    def g(key: str, fmt: str) -> str:
        v = stats.get(key)
        return "n/a" if v is None else format(v, fmt)

    if stats.get("mode") == "realtime":
        print(f"  {'loop rate achieved':<30s} {g('achieved_hz', '.1f'):>12s} Hz")
        miss = stats.get("deadline_miss_fraction")
        miss_text = "n/a" if miss is None else f"{100 * miss:.3f}"
        print(f"  {'deadline misses':<30s} {miss_text:>12s} %")
        print(
            f"  {'latency p50 / p99':<30s} {g('latency_p50_ms', '.3f'):>12s} / "
            f"{g('latency_p99_ms', '.3f')} ms"
        )
    else:
        print(f"  {'steps per second (wall)':<30s} {g('steps_per_s', '.0f'):>12s} /s")
    cpu = ", ".join(f"{k} {v:.0f}%" for k, v in stats.get("cpu_percent", {}).items())
    print(f"  {'CPU per process':<30s} {cpu}")
