"""Player options, late topic discovery and parameter validation over real DDS.

- ``dualstage bag record --all`` started before any publisher discovers the topics as they
  appear;
- ``bag_player`` with ``rate``, ``topics``, ``remap``, ``start_offset_s`` and ``clock``:
  only the chosen topic, renamed, from the offset on, twice as fast, with ``/clock`` = bag time;
- bad recorder parameters are refused at start-up with a reason naming the parameter.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ros_env
from test_dds_bag_record import Procs, _publish, _recorder, _stop, procs_factory  # noqa: F401

from dualstage_ros.bag import bag_info, iter_messages
from dualstage_ros.bag.cdr import decode_clock, decode_joint_state

pytestmark = pytest.mark.timeout(120)


def test_all_topics_discovered_late_and_player_options(
    procs_factory: type[Procs],  # noqa: F811 - the fixture imported above
) -> None:
    procs = procs_factory(42)
    bag_a = procs.tmp / "all_topics"
    # recorder first (`dualstage bag record --all`, i.e. bag.record()), with no knowledge of the
    # types: the topics appear later
    ready = procs.tmp / "recorder_all.ready"
    rec = procs.start(
        "recorder_all",
        "-m",
        "dualstage_ros.cli",
        "bag",
        "record",
        str(bag_a),
        "--all",
        "--discovery-period",
        "0.05",
        "--ready-file",
        str(ready),
    )
    deadline = time.monotonic() + 30
    while not ready.exists():
        assert rec.poll() is None and time.monotonic() < deadline, procs.log("recorder_all")
        time.sleep(0.05)
    published = _publish(procs, 500.0, 1000)  # 2 s, 3 topics
    assert _stop(rec) == 0, procs.log("recorder_all")
    info = bag_info(bag_a)
    assert info.complete
    for topic in ("/joint_states", "/reference", "/command"):
        assert info.topics[topic].message_count == published[topic.lstrip("/")]

    procs2 = procs_factory(44)
    bag_b = procs.tmp / "replayed"
    rec_b = _recorder(
        procs2, "recorder_b", bag_b, "topics:=[/axis2/joint_states,/clock,/reference]"
    )
    player = procs2.start(
        "player",
        "-m",
        "dualstage_ros.nodes.bag_player",
        "--ros-args",
        "-p",
        f"bag:={bag_a}",
        "-p",
        "rate:=2.0",
        "-p",
        "topics:=[joint_states]",
        "-p",
        "remap:=['joint_states:=/axis2/joint_states']",
        "-p",
        "start_offset_s:=1.0",
        "-p",
        "clock:=true",
        "-p",
        "wait_for_subscribers_s:=20.0",
    )
    assert player.wait(timeout=60) == 0, procs2.log("player")
    time.sleep(0.3)
    assert _stop(rec_b) == 0, procs2.log("recorder_b")

    orig = list(iter_messages(bag_a, ["/joint_states"]))
    t_off = orig[0].log_time_ns + 1_000_000_000
    expected = [m for m in orig if m.log_time_ns >= t_off]
    got = list(iter_messages(bag_b))
    topics = {m.topic for m in got}
    assert topics == {"/axis2/joint_states", "/clock"}  # /reference was not played
    js = [m for m in got if m.topic == "/axis2/joint_states"]
    assert [m.data for m in js] == [m.data for m in expected]
    assert decode_joint_state(js[0].data).name == ("coarse", "fine")
    # twice as fast: the replayed span is half the original one
    span_orig = (expected[-1].log_time_ns - expected[0].log_time_ns) * 1e-9
    span_new = (js[-1].log_time_ns - js[0].log_time_ns) * 1e-9
    assert span_new == pytest.approx(span_orig / 2.0, abs=0.02)
    # /clock carries the bag time of the message that follows it
    clocks = [decode_clock(m.data) for m in got if m.topic == "/clock"]
    assert clocks == [m.log_time_ns for m in expected]
    assert np.all(np.diff(clocks) > 0)


@pytest.mark.parametrize(
    ("param", "needle"),
    [
        ("compression:=gzip", "compression"),
        ("chunk_interval_s:=5.0", "chunk_interval_s"),
        ("qos_depth:=0", "qos_depth"),
    ],
)
def test_bad_recorder_parameters_are_refused(tmp_path: Path, param: str, needle: str) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dualstage_ros.nodes.bag_recorder",
            "--ros-args",
            "-p",
            f"output:={tmp_path / 'bag'}",
            "-p",
            param,
        ],
        env=ros_env(47),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert needle in proc.stderr and "expected" in proc.stderr
    assert not (tmp_path / "bag").exists()  # refused before creating anything
