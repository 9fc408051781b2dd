"""Shared plumbing of the node executables: spec helpers, real-time priority, the spin loop.

Every node's ``main()`` runs :func:`run_nodes`: ``rclpy.init``; build the node(s); one
``EventsExecutor`` driven by ``spin_once(timeout_sec=...)`` (its ``spin()`` busy-loops) until a node
says it is done or SIGINT / SIGTERM requests a shutdown (:mod:`._shutdown`: the signal only sets a
flag, rclpy runs with ``SignalHandlerOptions.NO``, so no callback ever sees a ``KeyboardInterrupt``
or a context shut down under it); ``KeyboardInterrupt`` / ``ExternalShutdownException`` (a
library caller's own signals, ``rclpy.shutdown()`` elsewhere) end it quietly too; a
:class:`DualStageError` at start-up (bad parameter, unstable gains, unknown driver) is printed as
``<node>: error: <reason>`` and the process exits with status 2 -- a node with a bad
configuration never starts moving. ``destroy_node`` and ``rclpy.try_shutdown`` always run.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from ..core.errors import DualStageError
from ..core.limits import LimitsConfig
from ..core.model import DualStageModel
from ..core.simulate import SimConfig
from ..core.spec import ParamSpec, flat_specs, flat_specs_one
from ..params import node_spec
from . import _shutdown

__all__ = [
    "MODES",
    "LocalBus",
    "common_specs",
    "init_rclpy",
    "mode_spec",
    "rt_priority_spec",
    "run_nodes",
    "running",
    "set_rt_priority",
    "steady_clock",
]

MODES = ("lockstep", "realtime")


def mode_spec() -> ParamSpec:
    return node_spec(
        "mode",
        "lockstep",
        "lockstep: deterministic, paced by the stage over /clock; realtime: wall-clock timers",
        choices=MODES,
    )


def rt_priority_spec() -> ParamSpec:
    return node_spec(
        "rt_priority",
        0,
        "SCHED_FIFO priority of the process where permitted (0 = off, normal scheduling)",
        lo=0,
        hi=99,
    )


def common_specs(with_nominal: bool = True) -> dict[str, ParamSpec]:
    """``control_rate_hz`` (+ ``nominal.*``), ``mode``, ``rt_priority``, ``limits.*``."""
    specs: dict[str, ParamSpec] = {"control_rate_hz": flat_specs_one(SimConfig, "control_rate_hz")}
    if with_nominal:
        specs.update(flat_specs(DualStageModel, "nominal."))
    specs["mode"] = mode_spec()
    specs["rt_priority"] = rt_priority_spec()
    specs.update(flat_specs(LimitsConfig, "limits."))  # the safety envelope (core.limits)
    return specs


def recorder_spec() -> ParamSpec:
    """``wait_for_recorder``: the launcher sets it (``/**``) when a bag recorder runs."""
    return node_spec(
        "wait_for_recorder",
        False,
        "a bag recorder reads the contract topics: wait until it is matched before the first "
        "message (stage: before step 0; trajectory and controller: before their first publish), "
        "so the bag holds every message",
    )


def wait_for_readers(pub: Any, need: int, timeout_s: float) -> bool:
    """Block until publisher ``pub`` has ``need`` matched readers, at most ``timeout_s`` [s].

    Used once, before a node's first message: DDS matches each writer/reader pair on its own,
    so a reader seen in the graph by one node may not yet be matched by another node's writer,
    and a volatile reliable writer drops what it publishes before the match. Matching runs in
    the middleware's threads, so polling here does not hold it up. Returns True when matched.
    """
    deadline = time.monotonic() + timeout_s
    while pub.get_subscription_count() < need:
        if time.monotonic() >= deadline or _shutdown.requested():
            return False
        time.sleep(0.001)
    return True


def steady_clock() -> Clock:
    """A steady (wall, monotonic) clock for timers that must tick even on sim time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def set_rt_priority(node: Node, priority: int) -> bool:
    """``SCHED_FIFO`` at ``priority`` for every thread of this process (the executor's and the
    middleware's receive threads; threads created later inherit it) where permitted.

    The kernel's real-time throttling (``sched_rt_runtime_us``, 95 % by default) still leaves
    the other processes some CPU. Logs the outcome; returns True when applied.
    """
    if priority <= 0:
        return False
    try:
        param = os.sched_param(priority)
        tids = [int(t) for t in os.listdir("/proc/self/task")] or [0]
        for tid in tids:
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
    except (PermissionError, OSError, AttributeError) as exc:
        node.get_logger().warning(f"rt_priority = {priority}: SCHED_FIFO not permitted ({exc})")
        return False
    node.get_logger().info(f"running with SCHED_FIFO priority {priority} ({len(tids)} threads)")
    return True


class LocalBus:
    """In-process delivery of the loop's topics between the nodes of one process (composed).

    A publishing node still publishes every message over DDS (recorder, tools, tests see the
    same topics) and also hands it to the local subscribers registered here, which then do not
    subscribe over DDS: no serialization round trip and no executor dispatch on the hot path.
    Deliveries are queued and run by :func:`run_nodes` after the current callback returns (FIFO,
    so a publisher's preallocated message is consumed before it is refilled), never re-entrantly.

    ``topics``: the topics whose publisher runs in this process (a subscriber takes the others
    over DDS); default all four loop topics (the three nodes composed).
    """

    LOOP_TOPICS = frozenset({"/clock", "joint_states", "reference", "command"})

    def __init__(self, topics: frozenset[str] | None = None) -> None:
        self.topics = self.LOOP_TOPICS if topics is None else frozenset(topics)
        self._subs: dict[str, list[Callable[[Any], None]]] = {}
        self._queue: deque[tuple[Callable[[Any], None], Any]] = deque()
        self.delivered = 0

    def carries(self, topic: str) -> bool:
        """Whether ``topic`` is published in this process (delivered by the bus)."""
        return topic in self.topics

    def subscribe(self, topic: str, callback: Callable[[Any], None]) -> None:
        """Register ``callback`` for ``topic`` (the relative or absolute name used in code)."""
        self._subs.setdefault(topic, []).append(callback)

    def deliver(self, topic: str, msg: Any) -> None:
        """Queue ``msg`` for every local subscriber of ``topic``."""
        for cb in self._subs.get(topic, ()):
            self._queue.append((cb, msg))

    @property
    def pending(self) -> int:
        return len(self._queue)

    def drain(self, limit: int = 64) -> int:
        """Run up to ``limit`` queued deliveries; returns how many ran."""
        q = self._queue
        n = 0
        while q and n < limit:
            cb, msg = q.popleft()
            cb(msg)
            n += 1
        self.delivered += n
        return n


def init_rclpy(args: Sequence[str] | None) -> None:
    """``rclpy.init`` for a node executable: this module's signal handlers (in the main
    thread) instead of rclpy's, which raise in callbacks and shut the context down under them.
    Elsewhere (a library caller's thread) rclpy's defaults stay."""
    from rclpy.signals import SignalHandlerOptions

    argv = list(args) if args is not None else None
    if _shutdown.install():
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    else:
        rclpy.init(args=argv)


def running() -> bool:
    """The context is up and no shutdown was requested (the spin loops' condition)."""
    return rclpy.ok() and not _shutdown.requested()


def run_nodes(
    name: str,
    factory: Callable[[], Sequence[Node]],
    args: Sequence[str] | None = None,
    done: Callable[[], bool] | None = None,
    exit_code: Callable[[], int] | None = None,
    bus: LocalBus | None = None,
) -> int:
    """Init rclpy, build the nodes, spin them on one EventsExecutor until ``done()`` or a
    shutdown request (SIGINT / SIGTERM); with a ``bus``, its queued local deliveries are run
    between executor events."""
    from rclpy.experimental import EventsExecutor

    init_rclpy(args)
    nodes: list[Node] = []
    code = 0
    try:
        if _shutdown.requested():  # stopped during the start-up imports: build nothing
            return code
        nodes = list(factory())
        executor: Any = EventsExecutor()
        for n in nodes:
            executor.add_node(n)
        # start-up objects (modules, nodes, preallocated messages) to the permanent generation:
        # the cyclic collector then only walks the little the loop allocates (shorter pauses)
        gc.collect()
        gc.freeze()
        spin_once = executor.spin_once
        ok = running
        if bus is None:
            while ok() and not (done is not None and done()):
                spin_once(timeout_sec=0.05)
        else:
            drain = bus.drain
            while ok() and not (done is not None and done()):
                spin_once(timeout_sec=0.0 if bus.pending else 0.05)
                drain()
        if exit_code is not None:
            code = exit_code()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DualStageError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        for n in nodes:
            with contextlib.suppress(Exception):  # shutting down: never mask the exit status
                n.destroy_node()
        rclpy.try_shutdown()
        _shutdown.finish()
    return code


def monotonic_ns() -> int:
    return time.monotonic_ns()
