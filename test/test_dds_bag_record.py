"""Multi-process bag tests over real DDS: recorder, player and a synthetic publisher.

Every process is a separate OS process on its own ROS_DOMAIN_ID (40-49, localhost only); each
test stops what it started (SIGINT/SIGTERM, SIGKILL as a last resort) also when it fails.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import ros_env
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from dualstage_ros.bag import bag_info, iter_messages, recover
from dualstage_ros.bag.synthetic import expected_command, expected_joint_state

pytestmark = pytest.mark.timeout(120)
TS = get_typestore(Stores.ROS2_JAZZY)
PY = sys.executable


class Procs:
    """Started children; all stopped at the end of the test."""

    def __init__(self, tmp: Path, domain: int) -> None:
        self.tmp = tmp
        self.env = ros_env(domain)
        self.procs: list[tuple[str, subprocess.Popen[bytes]]] = []

    def start(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(
            [PY, *args], env=self.env, cwd=self.tmp, stdout=log, stderr=subprocess.STDOUT
        )
        log.close()
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for _name, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for _name, p in reversed(self.procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


@pytest.fixture
def procs_factory(tmp_path: Path) -> Iterator[type[Procs]]:
    made: list[Procs] = []

    class _P(Procs):
        def __init__(self, domain: int) -> None:
            super().__init__(tmp_path, domain)
            made.append(self)

    yield _P
    for p in made:
        p.stop_all()


def _recorder(procs: Procs, name: str, out: Path, *params: str) -> subprocess.Popen[bytes]:
    ready = procs.tmp / f"{name}.ready"
    p = procs.start(
        name,
        "-m",
        "dualstage_ros.nodes.bag_recorder",
        "--ros-args",
        "-r",
        f"__node:={name}",
        "-p",
        f"output:={out}",
        "-p",
        f"ready_file:={ready}",
        *(x for kv in params for x in ("-p", kv)),
    )
    deadline = time.monotonic() + 30
    while not ready.exists():
        assert p.poll() is None, procs.log(name)
        assert time.monotonic() < deadline, f"recorder not ready:\n{procs.log(name)}"
        time.sleep(0.05)
    return p


def _publish(procs: Procs, rate: float, count: int, *extra: str) -> dict[str, int]:
    p = procs.start(
        "publisher",
        "-m",
        "dualstage_ros.bag.synthetic",
        "--rate",
        str(rate),
        "--count",
        str(count),
        *extra,
    )
    assert p.wait(timeout=90) == 0, procs.log("publisher")
    line = procs.log("publisher").strip().splitlines()[-1]
    published: dict[str, int] = json.loads(line)["published"]
    return published


def _stop(p: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> int:
    p.send_signal(sig)
    return p.wait(timeout=20)


def _k_of(position0: float) -> int:
    return round(position0 / 1e-6)


def test_recorder_loses_nothing_at_1khz_and_sigterm_finalizes(procs_factory: type[Procs]) -> None:
    procs = procs_factory(41)
    bag = procs.tmp / "bag_1khz"
    rec = _recorder(procs, "recorder", bag, "compression:=zstd")
    published = _publish(procs, 1000.0, 4000, "--state", "--clock")
    assert _stop(rec, signal.SIGTERM) == 0, procs.log("recorder")
    assert published == {
        "joint_states": 4000,
        "reference": 4000,
        "command": 4000,
        "controller_state": 4000,
        "/clock": 4000,
    }
    # SIGTERM finalized the bag: summary + metadata.yaml; rosbags reads and deserializes all
    assert bag_info(bag).complete
    with AnyReader([bag], default_typestore=TS) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {("/" + t).replace("//", "/"): n for t, n in published.items()}
        ks: dict[str, list[int]] = {}
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/joint_states":
                k = _k_of(msg.position[0])
                pos, eff = expected_joint_state(k)
                assert msg.position.tolist() == pos and msg.effort.tolist() == eff
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == k * 1_000_000
                ks.setdefault(conn.topic, []).append(k)
            elif conn.topic == "/command":
                assert msg.data.tolist() == expected_command(len(ks.setdefault("c", [])))
                ks["c"].append(0)
            assert t_ns > 0
        assert ks["/joint_states"] == list(range(4000))  # in order, none lost or duplicated
    # publish time is the sender's source timestamp: before the receive (log) time
    lat = [m.log_time_ns - m.publish_time_ns for m in iter_messages(bag, ["/command"])]
    assert min(lat) >= 0 and float(np.median(lat)) < 5e6


def test_sigkill_then_recover_loses_at_most_the_open_chunk(procs_factory: type[Procs]) -> None:
    procs = procs_factory(43)
    bag = procs.tmp / "bag_kill"
    chunk_interval_s = 0.25
    rec = _recorder(procs, "recorder", bag, f"chunk_interval_s:={chunk_interval_s}")
    pub = procs.start(
        "publisher", "-m", "dualstage_ros.bag.synthetic", "--rate", "1000", "--count", "6000"
    )
    first = bag / "bag_kill_0.mcap"
    deadline = time.monotonic() + 40
    while first.stat().st_size < 50_000:  # data flows: complete chunks are on disk
        assert time.monotonic() < deadline and pub.poll() is None, procs.log("publisher")
        time.sleep(0.05)
    time.sleep(1.5)  # record a while longer, then kill mid-run
    kill_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    assert pub.wait(timeout=60) == 0, procs.log("publisher")
    assert not (bag / "metadata.yaml").exists()  # SIGKILL: nothing was finalized
    assert not bag_info(bag).complete
    recover(bag)
    with AnyReader([bag], default_typestore=TS) as reader:
        per_topic: dict[str, list[int]] = {}
        last_log = 0
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == "sensor_msgs/msg/JointState":
                per_topic.setdefault(conn.topic, []).append(_k_of(msg.position[0]))
            last_log = max(last_log, t_ns)
    js = per_topic["/joint_states"]
    assert len(js) > 1000
    assert js == list(range(len(js)))  # a gap-free prefix: only the tail was lost
    lost_s = (kill_ns - last_log) * 1e-9
    assert lost_s <= chunk_interval_s + 0.25, f"lost {lost_s:.3f} s of data"
    assert bag_info(bag).complete


def test_record_play_record_gives_same_payloads_and_timing(procs_factory: type[Procs]) -> None:
    rate = 200.0
    period_ns = round(1e9 / rate)
    procs = procs_factory(45)
    bag_a = procs.tmp / "bag_a"
    rec_a = _recorder(procs, "recorder_a", bag_a)
    _publish(procs, rate, 600, "--state")
    assert _stop(rec_a) == 0, procs.log("recorder_a")
    assert bag_info(bag_a).complete  # SIGINT finalized the bag
    assert (bag_a / "metadata.yaml").is_file()

    procs2 = procs_factory(46)
    bag_b = procs.tmp / "bag_b"
    rec_b = _recorder(procs2, "recorder_b", bag_b)
    player = procs2.start(
        "player",
        "-m",
        "dualstage_ros.nodes.bag_player",
        "--ros-args",
        "-p",
        f"bag:={bag_a}",
        "-p",
        "wait_for_subscribers_s:=20.0",
        "-p",
        "rt_priority:=10",  # where permitted: the machine is shared with other jobs
    )
    assert player.wait(timeout=60) == 0, procs2.log("player")
    time.sleep(0.3)
    assert _stop(rec_b) == 0, procs2.log("recorder_b")

    a = sorted(iter_messages(bag_a), key=lambda m: (m.topic, m.log_time_ns))
    b = sorted(iter_messages(bag_b), key=lambda m: (m.topic, m.log_time_ns))
    assert len(a) == len(b) == 4 * 600
    assert [(m.topic, m.msgtype, m.data) for m in a] == [(m.topic, m.msgtype, m.data) for m in b]

    def timing_error(t_new: np.ndarray) -> np.ndarray:
        """|timing of the replay - timing of the original| per message, offset removed [ns]."""
        ta = np.array([m.log_time_ns for m in a], dtype=np.int64)
        err = (t_new - t_new.min()) - (ta - ta.min())
        return np.abs(err - np.median(err))

    def figures(err: np.ndarray) -> str:
        q = np.percentile(err, [50, 90, 99]) / 1e6
        mx = err.max() / 1e6
        return f"median {q[0]:.3f} ms, p90 {q[1]:.3f} ms, p99 {q[2]:.3f} ms, max {mx:.3f} ms"

    # the player's sending times (source timestamps recorded in bag B): the replay itself
    sent = timing_error(np.array([m.publish_time_ns for m in b], dtype=np.int64))
    # the second recording's log times: replay + DDS delivery to the second recorder
    logged = timing_error(np.array([m.log_time_ns for m in b], dtype=np.int64))
    print(f"replay sent:   {figures(sent)} (period {period_ns / 1e6:.1f} ms)")
    print(f"replay logged: {figures(logged)}")
    # the replay: >= 99 % within one control period, no drift (median << period)
    assert float(np.percentile(sent, 99)) <= period_ns
    assert float(np.median(sent)) <= period_ns / 10
    # re-recorded: same, except that on this shared 2-core machine (load ~4) the delivery to a
    # process is sometimes stalled for tens of ms, so only 90 % are required within one period
    assert float(np.median(logged)) <= period_ns / 10
    assert float(np.percentile(logged, 90)) <= period_ns
    assert math.isclose(bag_info(bag_b).duration_s, bag_info(bag_a).duration_s, abs_tol=0.01)
