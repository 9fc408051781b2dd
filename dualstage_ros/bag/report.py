"""Contract topics of a bag -> :class:`dualstage_ros.core.metrics.RunData` (``load_run``).

Samples are the ``joint_states`` messages (``t_k`` = header stamp, positions ``[y1, y2]``), in
stamp order; a stamp seen twice (lockstep re-publish) counts once. For each sample:

- reference: the ``reference`` message with the same stamp; if none (realtime mode), the newest
  one stamped before ``t_k``, propagated to ``t_k`` by the second-order Taylor expansion
  ``yr + vr*dt + ar*dt^2/2``, ``vr + ar*dt`` (as the controller does); before the first
  reference, the first one;
- command ``u_k``: the command echoing the sample's stamp (``layout.dim[1]`` labelled
  ``stamp``), else the first ``command`` received (bag order) after the sample's
  ``joint_states`` (the answer to state k); a sample without an answer keeps the previous
  command (zero before the first one);
- ``controller_state``: likewise by echoed stamp, else the first one received after the
  command of sample k (the controller publishes it right after that command; the next state
  may arrive in between).

The topics are looked up under any namespace: ``/ns/joint_states`` is used if no
``/joint_states`` exists (the first namespace in sorted order). ``info`` holds ``alpha`` and
``control_rate_hz`` from the run configuration stored in the bag (``dualstage_config``) when
present.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml  # type: ignore[import-untyped]

from ..core.errors import InputError
from ..core.metrics import RunData
from .cdr import decode_float64_multi_array, decode_joint_state
from .reader import BagMessage, read_bag

__all__ = ["CONTRACT_TOPICS", "config_info", "load_run", "resolve_contract_topics"]

CONTRACT_TOPICS = ("joint_states", "reference", "command", "controller_state")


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


def load_run(path: str | Path) -> RunData:
    """The run recorded in the bag at ``path`` (directory or ``.mcap``) as RunData."""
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
    states: list[tuple[int, float, float, int]] = []  # stamp, y1, y2, order
    refs: dict[int, tuple[float, float, float]] = {}
    answers: list[tuple[int, str, np.ndarray, int | None]] = []  # order, kind, data, stamp
    labels: tuple[str, ...] = ()
    seen_stamps: set[int] = set()
    for order, m in enumerate(msgs):
        kind = by_name[m.topic]
        if kind == "joint_states":
            js = decode_joint_state(m.data)
            if js.stamp_ns in seen_stamps or js.position.shape[0] < 2:
                continue
            seen_stamps.add(js.stamp_ns)
            states.append((js.stamp_ns, float(js.position[0]), float(js.position[1]), order))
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
            answers.append((order, kind, arr.data, _echoed_stamp(arr.dims)))
    if not states:
        raise InputError(f"bag {str(path)!r}: no joint_states samples")
    if not refs:
        raise InputError(f"bag {str(path)!r}: no reference samples")
    states.sort(key=lambda s: s[0])
    n = len(states)
    stamps = np.array([s[0] for s in states], dtype=np.int64)
    ref_stamps = np.array(sorted(refs), dtype=np.int64)
    ref_vals = np.array([refs[int(s)] for s in ref_stamps], dtype=np.float64)
    idx = np.searchsorted(ref_stamps, stamps, side="right") - 1
    idx_c = np.clip(idx, 0, len(ref_stamps) - 1)
    dt = np.where(idx >= 0, (stamps - ref_stamps[idx_c]) * 1e-9, 0.0)
    r0 = ref_vals[idx_c]
    yr = r0[:, 0] + r0[:, 1] * dt + 0.5 * r0[:, 2] * dt * dt
    vr = r0[:, 1] + r0[:, 2] * dt
    ar = r0[:, 2].copy()

    # answers: first command / controller_state after each state's arrival (bag order)
    order_of_state = np.array([s[3] for s in states], dtype=np.int64)
    arrival = np.argsort(order_of_state, kind="stable")  # states in arrival order
    arr_orders = order_of_state[arrival]
    u = np.zeros((n, 2))
    have_u = np.zeros(n, dtype=bool)
    k_int = len(labels)
    internals = np.full((n, k_int), np.nan) if k_int else None
    have_i = np.zeros(n, dtype=bool)
    index_of_stamp = {int(st): i for i, st in enumerate(stamps)}
    has_commands = any(kind == "command" for _o, kind, _d, _e in answers)
    last_cmd_k = -1
    for order, kind, data, echoed in answers:
        # a command that echoes its state's stamp answers that state (arrival order across
        # topics is not guaranteed, e.g. composed runs); else: the state received before it
        k_echo = index_of_stamp.get(echoed) if echoed is not None else None
        if k_echo is not None:
            k = k_echo
        else:
            pos = int(np.searchsorted(arr_orders, order, side="right")) - 1
            if pos < 0:
                continue
            k = int(arrival[pos])
        if kind == "command":
            if not have_u[k] and data.shape[0] >= 2:
                u[k] = data[:2]
                have_u[k] = True
                last_cmd_k = k
        elif internals is not None and data.shape[0] == k_int:
            # without an echoed stamp: the controller publishes controller_state right after
            # the command of the same step, so pair it with that command (the next state may
            # have arrived in between)
            if k_echo is None and has_commands:
                k = last_cmd_k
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
    info["samples_with_command"] = float(have_u.sum())
    return RunData(
        t=stamps.astype(np.float64) * 1e-9,
        y1=np.array([s[1] for s in states]),
        y2=np.array([s[2] for s in states]),
        yr=yr,
        vr=vr,
        ar=ar,
        u=u,
        internals=internals,
        internal_labels=labels if internals is not None else (),
        info=info,
    )


def _echoed_stamp(dims: Any) -> int | None:
    """The state stamp [ns] a command echoes in ``layout.dim[1]`` (label ``"stamp"``, size =
    sec, stride = nanosec; see ``conversions.fill_command``), or ``None``."""
    for dim in tuple(dims)[1:2]:
        if dim[0] == "stamp":
            return int(dim[1]) * 1_000_000_000 + int(dim[2])
    return None
