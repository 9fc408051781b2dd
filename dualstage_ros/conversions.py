"""The only module that converts ROS messages <-> core types (topic contract in docs/nodes.md).

Outgoing messages are preallocated once per publisher (``make_*``) and refilled in place
(``fill_*``): the float arrays are mutated element-wise, no per-message allocation. Incoming
messages are read with plain float indexing (no numpy).

Stamps are integer nanoseconds (``stamp_ns``), as ``builtin_interfaces/Time`` (sec, nanosec).

``command`` (std_msgs/Float64MultiArray): ``data = [u1, u2]``, ``layout.dim[0].label = "u1,u2"``
(size 2, stride 2). The controller also echoes the stamp of the state it answers in
``layout.dim[1]`` (label ``"stamp"``, ``size = sec``, ``stride = nanosec``); it is optional for
other publishers (a command without it is taken as the answer to the newest state).

Horizon (issue 8): a command may carry the input of the next ``H`` periods,
``data = [u1_k, u2_k, u1_k+1, u2_k+1, ..., u1_k+H-1, u2_k+H-1]`` (``2 H`` values, period after
period from the period of the answered sample), announced by ``layout.dim[2]`` with label
``"horizon"``, ``size = H``, ``stride = 2``. The first pair is the command as before (a driver
that reads only ``data[0:2]`` is unaffected); without the ``"horizon"`` dim a command has one
pair (``H = 1``). The stage applies the pairs by the rule of ``core.timing``.

``~/run_summary`` (diagnostic_msgs/DiagnosticStatus) of the stage: its end-of-run statistics, one
``KeyValue`` per figure, the value as ``repr(float)`` (round-trips exactly; ``nan``/``inf``
allowed).

``safe_stop`` (diagnostic_msgs/DiagnosticStatus), published by each node that latches a safe stop
on every change of its latch: ``name`` the node's fully qualified name, level ERROR with the
reason in ``message`` while latched, level OK with an empty ``message`` when released.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from .core.errors import InputError
from .core.trajectory import RefSample
from .drivers.base import StageSample

__all__ = [
    "COMMAND_LABEL",
    "ENDPOINT_NAME",
    "HORIZON_LABEL",
    "JOINT_NAMES",
    "MOVE_START_LABEL",
    "STAMP_LABEL",
    "command_data",
    "command_horizon",
    "command_stamp_ns",
    "fill_clock",
    "fill_command",
    "fill_command_plan",
    "fill_internals",
    "fill_joint_states",
    "fill_move_start",
    "fill_reference",
    "goal_value",
    "joint_states_to_sample",
    "make_clock",
    "make_command",
    "make_goal",
    "make_internals",
    "make_joint_states",
    "make_move_start",
    "make_reference",
    "make_run_summary",
    "move_start_from_msg",
    "ns_to_time",
    "reference_from_msg",
    "run_summary_values",
    "set_stamp",
    "time_to_ns",
]

JOINT_NAMES: tuple[str, str] = ("coarse", "fine")
ENDPOINT_NAME = "endpoint"
COMMAND_LABEL = "u1,u2"
STAMP_LABEL = "stamp"
#: ``move_start`` data labels (``layout.dim[0]``); ``layout.dim[1]`` "stamp" = the start time
MOVE_START_LABEL = "target_m,final_target_m,start_position_m,clean_periods,armed"
HORIZON_LABEL = "horizon"
_NS = 1_000_000_000


# ----------------------------------------------------------------------------- stamps
def time_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return stamp.sec * _NS + stamp.nanosec


def set_stamp(stamp: Time, ns: int) -> None:
    """Write integer nanoseconds ``ns`` (>= 0) into a ``builtin_interfaces/Time`` in place."""
    sec, nsec = divmod(ns, _NS)
    stamp.sec = sec
    stamp.nanosec = nsec


def ns_to_time(ns: int) -> Time:
    """New ``builtin_interfaces/Time`` for ``ns``."""
    t = Time()
    set_stamp(t, ns)
    return t


# ----------------------------------------------------------------------------- /clock
def make_clock() -> Clock:
    return Clock()


def fill_clock(msg: Clock, ns: int) -> Clock:
    set_stamp(msg.clock, ns)
    return msg


# ----------------------------------------------------------------------------- joint_states
def make_joint_states(with_velocity: bool = True) -> JointState:
    """Preallocated ``joint_states``: name [coarse, fine], 2 positions, 2 (or 0) velocities, 2
    efforts."""
    msg = JointState()
    msg.name = list(JOINT_NAMES)
    msg.position = array("d", (0.0, 0.0))
    msg.velocity = array("d", (0.0, 0.0) if with_velocity else ())
    msg.effort = array("d", (0.0, 0.0))
    return msg


def fill_joint_states(msg: JointState, sample: StageSample, stamp_ns: int | None = None) -> None:
    """Fill a preallocated ``joint_states`` from a driver sample: position [y1, y2] m, velocity
    [v1, v2] m/s (emptied when the sample has none), effort = applied [u1, u2]; stamp =
    ``stamp_ns`` if given (realtime: wall-clock sample time) else ``sample.stamp_ns``."""
    set_stamp(msg.header.stamp, sample.stamp_ns if stamp_ns is None else stamp_ns)
    p = msg.position
    p[0], p[1] = sample.positions
    vel = sample.velocities
    v = msg.velocity
    if vel is None:
        if len(v):
            msg.velocity = array("d")
    else:
        if len(v) != 2:
            msg.velocity = array("d", (0.0, 0.0))
            v = msg.velocity  # the setter may store a copy
        v[0], v[1] = vel
    e = msg.effort
    e[0], e[1] = sample.applied


def joint_states_to_sample(msg: JointState) -> StageSample:
    """Read ``joint_states`` into a :class:`StageSample`; raises :class:`InputError` on a
    malformed message (names not [coarse, fine], wrong lengths, non-finite values).

    Velocity may be empty (position-only hardware: ``velocities = None``); effort may be empty
    (``applied = (nan, nan)``: unknown).
    """
    names = msg.name
    if len(names) != 2 or names[0] != JOINT_NAMES[0] or names[1] != JOINT_NAMES[1]:
        raise InputError(f"joint_states.name = {list(names)!r}: expected ['coarse', 'fine']")
    p = msg.position
    if len(p) != 2:
        raise InputError(f"joint_states.position has {len(p)} values: expected 2 [m]")
    y1 = p[0]
    y2 = p[1]
    if not (math.isfinite(y1) and math.isfinite(y2)):
        raise InputError(f"joint_states.position = [{y1}, {y2}]: expected finite values [m]")
    v = msg.velocity
    vel: tuple[float, float] | None
    if len(v) == 0:
        vel = None
    elif len(v) == 2:
        if not (math.isfinite(v[0]) and math.isfinite(v[1])):
            raise InputError(
                f"joint_states.velocity = [{v[0]}, {v[1]}]: expected finite values [m/s]"
            )
        vel = (v[0], v[1])
    else:
        raise InputError(f"joint_states.velocity has {len(v)} values: expected 0 or 2 [m/s]")
    e = msg.effort
    applied = (e[0], e[1]) if len(e) == 2 else (math.nan, math.nan)
    st = msg.header.stamp
    return StageSample(st.sec * _NS + st.nanosec, (y1, y2), vel, applied)


# ----------------------------------------------------------------------------- reference
def make_reference() -> JointState:
    """Preallocated ``reference``: name [endpoint], position, velocity, effort = [acceleration]."""
    msg = JointState()
    msg.name = [ENDPOINT_NAME]
    msg.position = array("d", (0.0,))
    msg.velocity = array("d", (0.0,))
    msg.effort = array("d", (0.0,))
    return msg


def fill_reference(msg: JointState, stamp_ns: int, ref: RefSample) -> None:
    """Fill ``reference`` for the time ``stamp_ns``: position [m], velocity [m/s], effort =
    acceleration [m/s^2]."""
    set_stamp(msg.header.stamp, stamp_ns)
    msg.position[0] = ref.position
    msg.velocity[0] = ref.velocity
    msg.effort[0] = ref.acceleration


def reference_from_msg(msg: JointState) -> tuple[int, RefSample]:
    """``reference`` -> (stamp_ns, RefSample); raises :class:`InputError` if malformed.
    A missing velocity / acceleration reads as 0."""
    p = msg.position
    if len(p) != 1:
        raise InputError(f"reference.position has {len(p)} values: expected 1 [m]")
    v = msg.velocity
    a = msg.effort
    pos = p[0]
    vel = v[0] if len(v) else 0.0
    acc = a[0] if len(a) else 0.0
    if not (math.isfinite(pos) and math.isfinite(vel) and math.isfinite(acc)):
        raise InputError(
            f"reference = (position {pos}, velocity {vel}, acceleration {acc}): expected finite"
        )
    st = msg.header.stamp
    return st.sec * _NS + st.nanosec, RefSample(pos, vel, acc)


# ----------------------------------------------------------------------------- command
def make_command(horizon: int = 1) -> Float64MultiArray:
    """Preallocated ``command``: data [u1, u2] (``horizon`` pairs), dim[0] "u1,u2", dim[1]
    "stamp" (sec, nanosec) and, for ``horizon > 1``, dim[2] "horizon" (size H, stride 2)."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise InputError(f"horizon = {horizon!r}: expected an integer >= 1 (pairs per command)")
    msg = Float64MultiArray()
    dims = [
        MultiArrayDimension(label=COMMAND_LABEL, size=2, stride=2),
        MultiArrayDimension(label=STAMP_LABEL, size=0, stride=0),
    ]
    if horizon > 1:
        dims.append(MultiArrayDimension(label=HORIZON_LABEL, size=horizon, stride=2))
    msg.layout.dim = dims
    msg.data = array("d", [0.0] * (2 * horizon))
    return msg


def fill_command_plan(msg: Float64MultiArray, pairs: Sequence[float], stamp_ns: int) -> None:
    """Fill a horizon ``command`` (``make_command(H)``) with the flat pairs of
    ``PCSMCController.plan`` (``2 H`` values) and the stamp of the state it answers."""
    d = msg.data
    if len(pairs) != len(d):
        raise InputError(f"command plan of {len(pairs)} values: expected {len(d)} (2 x horizon)")
    for i, x in enumerate(pairs):
        d[i] = x
    sec, nsec = divmod(stamp_ns, _NS)
    st = msg.layout.dim[1]
    st.size = sec
    st.stride = nsec


def command_horizon(msg: Float64MultiArray) -> int:
    """Pairs the command announces (``layout.dim[2]`` labelled ``"horizon"``), else 1."""
    dims = msg.layout.dim
    if len(dims) >= 3 and dims[2].label == HORIZON_LABEL:
        return int(dims[2].size)
    return 1


def fill_command(msg: Float64MultiArray, u1: float, u2: float, stamp_ns: int) -> None:
    """Fill ``command`` with normalized inputs and the stamp of the state it answers (a
    horizon command gets ``(u1, u2)`` in every pair: held)."""
    d = msg.data
    for i in range(0, len(d), 2):
        d[i] = u1
        d[i + 1] = u2
    sec, nsec = divmod(stamp_ns, _NS)
    st = msg.layout.dim[1]
    st.size = sec
    st.stride = nsec


def command_data(msg: Float64MultiArray) -> Sequence[float]:
    """The raw ``data`` of a command (validate with ``core.safety.check_command``)."""
    return msg.data


def command_stamp_ns(msg: Float64MultiArray) -> int | None:
    """Stamp of the state a command answers, or ``None`` when the publisher did not give it."""
    dims = msg.layout.dim
    if len(dims) >= 2 and dims[1].label == STAMP_LABEL:
        d = dims[1]
        return int(d.size) * _NS + int(d.stride)
    return None


# ----------------------------------------------------------------------------- controller_state
def make_internals(labels: Sequence[str]) -> Float64MultiArray:
    """Preallocated ``controller_state``: dim[0].label = comma-joined labels, data zeros."""
    msg = Float64MultiArray()
    n = len(labels)
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=n, stride=n)]
    msg.data = array("d", [0.0] * n)
    return msg


def fill_internals(msg: Float64MultiArray, internals: Sequence[float]) -> None:
    """Copy the controller internals (order = the labels) into a preallocated message."""
    d = msg.data
    for i, x in enumerate(internals):
        d[i] = x


# ----------------------------------------------------------------------------- move_start
def make_move_start() -> Float64MultiArray:
    """``move_start`` event: dim[0] = :data:`MOVE_START_LABEL` (5 values), dim[1] ``"stamp"``
    (sec, nanosec) = the time the first move starts (t = 0 of the reference, stage clock)."""
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=MOVE_START_LABEL, size=5, stride=5),
        MultiArrayDimension(label=STAMP_LABEL, size=0, stride=0),
    ]
    msg.data = array("d", [0.0] * 5)
    return msg


def fill_move_start(
    msg: Float64MultiArray,
    stamp_ns: int,
    target_m: float,
    final_target_m: float,
    start_position_m: float,
    clean_periods: int,
    armed: bool,
) -> None:
    """Fill a ``move_start`` event (targets and start position [m], clean periods seen)."""
    d = msg.data
    d[0] = float(target_m)
    d[1] = float(final_target_m)
    d[2] = float(start_position_m)
    d[3] = float(clean_periods)
    d[4] = 1.0 if armed else 0.0
    sec, nsec = divmod(int(stamp_ns), _NS)
    st = msg.layout.dim[1]
    st.size = sec
    st.stride = nsec


def move_start_from_msg(msg: Float64MultiArray) -> tuple[int, dict[str, float]]:
    """(start stamp [ns], labelled values) of a ``move_start`` event; raises
    :class:`InputError` when the stamp is missing."""
    stamp = command_stamp_ns(msg)
    if stamp is None:
        raise InputError("move_start: expected layout.dim[1] 'stamp' (the start time)")
    labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
    return stamp, {k: float(v) for k, v in zip(labels, msg.data, strict=False)}


# ----------------------------------------------------------------------------- goal
def make_goal(target_m: float) -> Float64:
    return Float64(data=float(target_m))


def goal_value(msg: Float64) -> float:
    """Target [m] of a ``goal``; raises :class:`InputError` if not finite."""
    x = msg.data
    if not math.isfinite(x):
        raise InputError(f"goal = {x}: expected a finite target [m]")
    return float(x)


def make_run_summary(
    name: str, message: str, values: Mapping[str, float], hardware_id: str = ""
) -> DiagnosticStatus:
    """The stage's end-of-run statistics as a ``DiagnosticStatus`` (level OK)."""
    st = DiagnosticStatus()
    st.level = DiagnosticStatus.OK
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=k, value=repr(float(v))) for k, v in values.items()]
    return st


def run_summary_values(msg: DiagnosticStatus) -> dict[str, float]:
    """The figures of a ``~/run_summary`` message; values that are not numbers are skipped."""
    out: dict[str, float] = {}
    for kv in msg.values:
        try:
            out[str(kv.key)] = float(kv.value)
        except ValueError:
            continue
    return out


def make_safe_stop(node: str, reason: str) -> DiagnosticStatus:
    """A node's safe-stop state: ``reason`` non-empty = latched (ERROR), ``""`` = released (OK)."""
    st = DiagnosticStatus()
    st.level = DiagnosticStatus.ERROR if reason else DiagnosticStatus.OK
    st.name = node
    st.message = reason
    return st


def safe_stop_from_msg(msg: DiagnosticStatus) -> tuple[str, str]:
    """``(node, reason)`` of a ``safe_stop`` message; the reason is ``""`` unless the level is
    ERROR (a latched stop without a message reads as ``"safe stop"``)."""
    level = msg.level
    lvl = int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)
    if lvl < int.from_bytes(DiagnosticStatus.ERROR, "little"):
        return str(msg.name), ""
    return str(msg.name), str(msg.message) or "safe stop"
