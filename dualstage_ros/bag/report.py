"""Contract topics of a bag -> :class:`dualstage_ros.core.metrics.RunData` (``load_run``).

Samples are the ``joint_states`` messages (``t_k`` = header stamp, positions ``[y1, y2]``), in
stamp order; a stamp seen twice (lockstep re-publish) counts once. For each sample:

- reference: the ``reference`` message with the same stamp; if none (realtime mode), the newest
  one stamped before ``t_k``, propagated to ``t_k`` by the second-order Taylor expansion
  ``yr + vr*dt + ar*dt^2/2``, ``vr + ar*dt`` (as the controller does); before the first
  reference, the first one;
- command ``u_k``: the command echoing the sample's stamp (``layout.dim[1]`` labelled
  ``stamp``), else the newest ``joint_states`` published before the command (publication order:
  the senders' source timestamps, i.e. the bag's publish times, ties and bags without them in
  bag order); a sample without an answer keeps the previous command (zero before the first);
- ``controller_state``: likewise by echoed stamp, else the command its controller published
  just before it (delivery to the recorder may reorder topics, publication order does not).

Time axis: relative to the move start. ``t = (stamp - t_start)`` [s] with ``t_start`` the stamp
of the trajectory generator's ``move_start`` event (the reference's t = 0, on the stage's clock);
samples before it (the loop arming at rest, realtime) are left out (``info["samples_before_start"]``
counts them). Without the event: sim-time stamps (lockstep) are kept as they are, wall-clock
stamps (after 1973) start at the first sample. ``info["move_start_epoch_s"]`` is the origin.

Loop timing (``core.metrics.loop_timing``, over the samples kept): publish time of each state and
of its first answer (the senders' source timestamps) -> ``info`` keys of
``core.metrics.LOOP_TIMING_KEYS`` (deadline misses, overruns, latency percentiles).

The topics are looked up under any namespace: ``/ns/joint_states`` is used if no
``/joint_states`` exists (the first namespace in sorted order). ``info`` holds ``alpha`` and
``control_rate_hz`` from the run configuration stored in the bag (``dualstage_config``) when
present.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml  # type: ignore[import-untyped]
from numpy.typing import NDArray

from ..core.errors import InputError
from ..core.metrics import RunData, loop_timing
from ..core.timing import AppliedInputs, reconstruct_applied
from .cdr import decode_float64_multi_array, decode_joint_state
from .reader import BagMessage, read_bag

__all__ = [
    "CONTRACT_TOPICS",
    "RecordedTicks",
    "config_info",
    "load_applied",
    "load_run",
    "load_ticks",
    "resolve_contract_topics",
]

CONTRACT_TOPICS = ("joint_states", "reference", "command", "controller_state", "move_start")
#: a stamp after this [ns] is on the wall clock (epoch), not sim time (~1973)
_EPOCH_NS = 100_000_000 * 1_000_000_000


def resolve_contract_topics(names: Iterable[str]) -> dict[str, str]:
    """Map each contract topic (relative name) to the bag's absolute topic name."""
    names = sorted(set(names))
    out: dict[str, str] = {}
    for rel in CONTRACT_TOPICS:
        if "/" + rel in names:
            out[rel] = "/" + rel
            continue
        cands = [n for n in names if n.endswith("/" + rel)]
        if cands:
            out[rel] = cands[0]
    # keep one namespace: prefer the namespace of joint_states
    js = out.get("joint_states")
    if js is not None:
        ns = js[: -len("joint_states")]
        for rel in CONTRACT_TOPICS:
            if ns + rel in names:
                out[rel] = ns + rel
    return out


def config_info(config_yaml: str | None) -> dict[str, float]:
    """``alpha`` and ``control_rate_hz`` from a node-keyed ros__parameters YAML (if present)."""
    info: dict[str, float] = {}
    if not config_yaml:
        return info
    try:
        doc = yaml.safe_load(config_yaml)
    except yaml.YAMLError:
        return info
    if not isinstance(doc, dict):
        return info

    def params(node: str) -> dict[str, Any]:
        entry = doc.get(node)
        if isinstance(entry, dict) and isinstance(entry.get("ros__parameters"), dict):
            p: dict[str, Any] = entry["ros__parameters"]
            return p
        return {}

    shared = params("/**")
    traj = params("trajectory_generator")
    rate = traj.get("control_rate_hz", shared.get("control_rate_hz"))
    if isinstance(rate, (int, float)) and not isinstance(rate, bool):
        info["control_rate_hz"] = float(rate)
    alpha = traj.get("alpha", shared.get("alpha"))
    if isinstance(alpha, (int, float)) and not isinstance(alpha, bool):
        info["alpha"] = float(alpha)
    return info


@dataclass(frozen=True)
class RecordedTicks:
    """The timing of a recorded run (:func:`load_ticks`), every sample (arming included).

    ``k``: sample index on the grid, ``round((stamp - origin) / T)`` (negative before the move
    start); ``arrival``: index of the newest sample published before the first answer to each
    sample (its own index = on time; -1 = never answered); ``origin_ns``: the move start;
    ``period_ns``: ``T``.
    """

    k: NDArray[np.int64]
    arrival: NDArray[np.int64]
    origin_ns: int
    period_ns: int


def load_ticks(path: str | Path) -> RecordedTicks:
    """The sample grid and the answers' arrival of the bag at ``path`` (for ``core.replay``)."""
    p = _parse(path)
    stamps, sent, ans = p.stamps, p.state_sent, p.answer_sent
    k = np.rint((stamps - p.origin) / p.period).astype(np.int64)
    order = np.maximum.accumulate(sent)  # publish times of the states, made non-decreasing
    arrival = np.searchsorted(order, ans, side="right") - 1
    idx = np.arange(stamps.shape[0])
    arrival = np.where(ans >= 0, np.maximum(arrival, idx), -1).astype(np.int64)
    return RecordedTicks(k, arrival, p.origin, p.period)


def load_run(path: str | Path) -> RunData:
    """The run recorded in the bag at ``path`` (directory or ``.mcap``) as RunData."""
    p = _parse(path)
    stamps, origin, states, info = p.stamps, p.origin, p.states, p.info
    keep = np.flatnonzero(stamps >= origin)
    if keep.size == 0:
        raise InputError(
            f"bag {str(path)!r}: no joint_states sample at or after the move start ({origin} ns)"
        )
    s = np.s_[int(keep[0]) :]
    info["samples_before_start"] = float(keep[0])
    info["move_start_epoch_s"] = origin * 1e-9
    info["samples_with_command"] = float(p.have_u[s].sum())
    kept = stamps[s]
    timing = loop_timing(kept, p.state_sent[s], p.answer_sent[s], p.period)
    for key, value in timing.to_dict().items():
        info[key] = float("nan") if value is None else float(value)
    internals = p.internals
    return RunData(
        t=(kept - origin).astype(np.float64) * 1e-9,
        y1=np.array([states[int(st)][0] for st in kept]),
        y2=np.array([states[int(st)][1] for st in kept]),
        yr=p.yr[s],
        vr=p.vr[s],
        ar=p.ar[s],
        u=p.u[s],
        internals=internals[s] if internals is not None else None,
        internal_labels=p.labels if internals is not None else (),
        info=info,
    )


def load_applied(path: str | Path) -> AppliedInputs:
    """The input applied in every period of the bag at ``path``, from the first sample at or
    after the move start (the time axis of :func:`load_run`): each sample's
    ``joint_states.effort`` (the input of the period before it) and the commands' horizons
    (``core.timing.reconstruct_applied``: the periods of a late tick, the delay of each)."""
    p = _parse(path)
    stamps, origin, period = p.stamps, p.origin, p.period
    keep = np.flatnonzero(stamps >= origin)
    if keep.size < 2:
        raise InputError(f"bag {str(path)!r}: fewer than 2 joint_states samples after the start")
    kept = stamps[int(keep[0]) :]
    rel = kept - origin
    ks = np.rint(rel / period).astype(np.int64)
    if np.any(np.diff(ks) <= 0):
        raise InputError(
            f"bag {str(path)!r}: the joint_states stamps are not on a {period} ns period grid"
        )
    rep = np.array([p.efforts.get(int(st), (np.nan, np.nan)) for st in kept], dtype=np.float64)
    off = int(keep[0])
    commands = {int(ks[i - off]): d for i, d in p.plans.items() if i >= off}
    return reconstruct_applied(ks, rep, commands, period * 1e-9)


@dataclass
class _Parsed:
    stamps: NDArray[np.int64]
    states: dict[int, tuple[float, float]]
    velocities: dict[int, tuple[float, float]]
    yr: NDArray[np.float64]
    vr: NDArray[np.float64]
    ar: NDArray[np.float64]
    u: NDArray[np.float64]
    have_u: NDArray[np.bool_]
    internals: NDArray[np.float64] | None
    labels: tuple[str, ...]
    state_sent: NDArray[np.int64]
    answer_sent: NDArray[np.int64]
    origin: int
    period: int
    info: dict[str, float]
    efforts: dict[int, tuple[float, float]]  # stamp -> joint_states.effort (input applied)
    plans: dict[int, NDArray[np.float64]]  # sample index -> data of its first command


def _parse(path: str | Path) -> _Parsed:
    """Every sample of the bag (module doc), with the publish times and the move start."""
    topics: dict[str, str] = {}

    def select(types: dict[str, str]) -> list[str]:
        topics.update(resolve_contract_topics(types))
        return list(topics.values())

    contents = read_bag(path, select)
    if "joint_states" not in topics or "reference" not in topics:
        raise InputError(
            f"bag {str(path)!r}: expected the contract topics joint_states and reference, "
            f"found {sorted(contents.topic_types)}"
        )
    by_name = {v: k for k, v in topics.items()}
    msgs: list[BagMessage] = contents.messages
    states: dict[int, tuple[float, float]] = {}  # stamp -> (y1, y2), first message wins
    velocities: dict[int, tuple[float, float]] = {}  # stamp -> (v1, v2) when measured
    efforts: dict[int, tuple[float, float]] = {}  # stamp -> applied (u1, u2) when reported
    refs: dict[int, tuple[float, float, float]] = {}
    # (publish time, bag order, kind, data or state stamp, echoed stamp) of every
    # joint_states / command / controller_state message
    events: list[tuple[int, int, str, Any, int | None]] = []
    labels: tuple[str, ...] = ()
    move_start: int | None = None
    for order, m in enumerate(msgs):
        kind = by_name[m.topic]
        if kind == "move_start":
            if move_start is None:
                move_start = _echoed_stamp(decode_float64_multi_array(m.data).dims)
            continue
        if kind == "joint_states":
            js = decode_joint_state(m.data)
            if js.position.shape[0] < 2:
                continue
            states.setdefault(js.stamp_ns, (float(js.position[0]), float(js.position[1])))
            if js.velocity.shape[0] >= 2:
                velocities.setdefault(js.stamp_ns, (float(js.velocity[0]), float(js.velocity[1])))
            if js.effort.shape[0] >= 2:
                efforts.setdefault(js.stamp_ns, (float(js.effort[0]), float(js.effort[1])))
            events.append((m.publish_time_ns, order, kind, js.stamp_ns, None))
        elif kind == "reference":
            rs = decode_joint_state(m.data)
            pos = float(rs.position[0]) if rs.position.shape[0] else 0.0
            vel = float(rs.velocity[0]) if rs.velocity.shape[0] else 0.0
            acc = float(rs.effort[0]) if rs.effort.shape[0] else 0.0
            refs.setdefault(rs.stamp_ns, (pos, vel, acc))
        else:
            arr = decode_float64_multi_array(m.data)
            if kind == "controller_state" and not labels and arr.dims:
                labels = tuple(x for x in arr.dims[0][0].split(",") if x)
            events.append((m.publish_time_ns, order, kind, arr.data, _echoed_stamp(arr.dims)))
    if not states:
        raise InputError(f"bag {str(path)!r}: no joint_states samples")
    if not refs:
        raise InputError(f"bag {str(path)!r}: no reference samples")
    stamps = np.array(sorted(states), dtype=np.int64)
    n = len(stamps)
    ref_stamps = np.array(sorted(refs), dtype=np.int64)
    ref_vals = np.array([refs[int(s)] for s in ref_stamps], dtype=np.float64)
    idx = np.searchsorted(ref_stamps, stamps, side="right") - 1
    idx_c = np.clip(idx, 0, len(ref_stamps) - 1)
    dt = np.where(idx >= 0, (stamps - ref_stamps[idx_c]) * 1e-9, 0.0)
    r0 = ref_vals[idx_c]
    yr = r0[:, 0] + r0[:, 1] * dt + 0.5 * r0[:, 2] * dt * dt
    vr = r0[:, 1] + r0[:, 2] * dt
    ar = r0[:, 2].copy()

    # Answers, swept in publication order (publish time = the sender's source timestamp; ties
    # and bags without it: bag order): a command answers the state its echoed stamp names,
    # else the newest state published before it; a controller_state belongs to the command
    # its controller published just before it (or its echoed stamp).
    u = np.zeros((n, 2))
    have_u = np.zeros(n, dtype=bool)
    plans: dict[int, NDArray[np.float64]] = {}
    k_int = len(labels)
    internals = np.full((n, k_int), np.nan) if k_int else None
    have_i = np.zeros(n, dtype=bool)
    index_of_stamp = {int(st): i for i, st in enumerate(stamps)}
    has_commands = any(e[2] == "command" for e in events)
    last_state_k = -1
    last_cmd_k = -1
    state_sent = np.full(n, -1, dtype=np.int64)  # publish time of each state [ns]
    answer_sent = np.full(n, -1, dtype=np.int64)  # publish time of its first answer [ns]
    for pub, _order, kind, payload, echoed in sorted(events, key=lambda e: (e[0], e[1])):
        if kind == "joint_states":
            last_state_k = index_of_stamp[int(payload)]
            if state_sent[last_state_k] < 0:
                state_sent[last_state_k] = pub
            continue
        k_echo = index_of_stamp.get(echoed) if echoed is not None else None
        data = payload
        if kind == "command":
            k = last_state_k if k_echo is None else k_echo
            if k >= 0 and not have_u[k] and data.shape[0] >= 2:
                u[k] = data[:2]
                have_u[k] = True
                answer_sent[k] = pub
                plans[k] = data
            last_cmd_k = k
        elif internals is not None and data.shape[0] == k_int:
            k_prev = last_cmd_k if has_commands else last_state_k
            k = k_prev if k_echo is None else k_echo
            if k >= 0 and not have_i[k]:
                internals[k] = data
                have_i[k] = True
    for k in range(1, n):  # hold the previous answer where none arrived
        if not have_u[k]:
            u[k] = u[k - 1]
        if internals is not None and not have_i[k]:
            internals[k] = internals[k - 1]
    if internals is not None:
        internals = np.nan_to_num(internals, nan=0.0)
    info = config_info(contents.config_yaml)
    # the time axis starts at the move start (module doc)
    if move_start is not None:
        origin = int(move_start)
    elif int(stamps[0]) > _EPOCH_NS:
        origin = int(stamps[0])
    else:
        origin = 0
    rate = info.get("control_rate_hz")
    if rate is not None and rate > 0.0:
        period = round(1e9 / rate)
    elif n > 1:
        period = max(1, int(np.median(np.diff(stamps))))
    else:
        period = 1
    return _Parsed(
        stamps, states, velocities, yr, vr, ar, u, have_u, internals, labels, state_sent,
        answer_sent, origin, period, info, efforts, plans,
    )  # fmt: skip


def _echoed_stamp(dims: Any) -> int | None:
    """The state stamp [ns] a command echoes in ``layout.dim[1]`` (label ``"stamp"``, size =
    sec, stride = nanosec; see ``conversions.fill_command``), or ``None``."""
    for dim in tuple(dims)[1:2]:
        if dim[0] == "stamp":
            return int(dim[1]) * 1_000_000_000 + int(dim[2])
    return None
