"""Bag writer/reader/recover/report without DDS, checked against independent readers.

Independent readers: ``rosbags`` (AnyReader on the bag directory, deserializing every message with
its own Jazzy type store) and ``mcap`` + ``mcap_ros2`` (decoding with the schema text we wrote).
Payloads are produced by ``rosbags``' serializer, so our CDR codec is checked against it too.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from dualstage_ros.bag import (
    BagWriter,
    bag_info,
    iter_messages,
    load_run,
    qos_profile,
    read_config_yaml,
    recover,
)
from dualstage_ros.bag.cdr import (
    decode_float64_multi_array,
    decode_joint_state,
    encode_float64_multi_array,
    encode_joint_state,
)
from dualstage_ros.bag.msgdefs import DELIMITER, full_definition, interface_file
from dualstage_ros.core.errors import ConfigurationError, InputError
from dualstage_ros.core.metrics import compute_metrics

TS = get_typestore(Stores.ROS2_JAZZY)
JS = "sensor_msgs/msg/JointState"
FMA = "std_msgs/msg/Float64MultiArray"
PERIOD_NS = 1_000_000  # 1 kHz


def _js(k: int) -> bytes:
    """JointState of step k serialized by rosbags (independent of our codec)."""
    time_t = TS.types["builtin_interfaces/msg/Time"]
    header_t = TS.types["std_msgs/msg/Header"]
    joint_state_t = TS.types[JS]
    sec, nsec = divmod(k * PERIOD_NS, 1_000_000_000)
    msg = joint_state_t(
        header=header_t(stamp=time_t(sec=sec, nanosec=nsec), frame_id=""),
        name=["coarse", "fine"],
        position=np.array([k * 1e-6, -k * 1e-9]),
        velocity=np.array([], dtype=np.float64),
        effort=np.array([math.sin(k / 10), 0.5]),
    )
    return bytes(TS.serialize_cdr(msg, JS))


def _cmd(k: int) -> bytes:
    dim_t = TS.types["std_msgs/msg/MultiArrayDimension"]
    layout_t = TS.types["std_msgs/msg/MultiArrayLayout"]
    msg_t = TS.types[FMA]
    msg = msg_t(
        layout=layout_t(dim=[dim_t(label="u1,u2", size=2, stride=2)], data_offset=0),
        data=np.array([math.sin(k / 10), math.cos(k / 10)]),
    )
    return bytes(TS.serialize_cdr(msg, FMA))


def _write_bag(path: Path, n: int, **kw: object) -> BagWriter:
    w = BagWriter(path, **kw)  # type: ignore[arg-type]
    q = [qos_profile(depth=100)]
    w.add_topic("/joint_states", JS, q)
    w.add_topic("/command", FMA, q)
    w.add_config_yaml("trajectory_generator:\n  ros__parameters:\n    alpha: 0.9\n")
    for k in range(n):
        t = k * PERIOD_NS
        w.write("/joint_states", _js(k), t, t - 1000, sequence=k)
        w.write("/command", _cmd(k), t + 10_000, t + 5_000)
    return w


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_roundtrip_with_independent_readers(tmp_path: Path, compression: str) -> None:
    n = 1500
    bag = tmp_path / "run"
    _write_bag(bag, n, compression=compression, chunk_size=16 * 1024).close()

    # rosbags: metadata.yaml + every message deserialized with its own Jazzy type store
    with AnyReader([bag], default_typestore=TS) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: (c.msgtype, c.msgcount) for t, c in conns.items()} == {
            "/joint_states": (JS, n),
            "/command": (FMA, n),
        }
        qos = conns["/joint_states"].ext.offered_qos_profiles[0]
        assert qos.depth == 100 and qos.reliability.name == "RELIABLE"
        seen = {"/joint_states": 0, "/command": 0}
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            k = seen[conn.topic]
            seen[conn.topic] += 1
            if conn.topic == "/joint_states":
                assert t_ns == k * PERIOD_NS
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == k * PERIOD_NS
                assert list(msg.name) == ["coarse", "fine"]
                assert msg.position.tolist() == [k * 1e-6, -k * 1e-9]
                assert bytes(raw) == _js(k)
            else:
                assert t_ns == k * PERIOD_NS + 10_000
                assert msg.data.tolist() == [math.sin(k / 10), math.cos(k / 10)]
                assert msg.layout.dim[0].label == "u1,u2"
        assert seen == {"/joint_states": n, "/command": n}

    # mcap + ros2 decoder: profile, encodings, schema text, channel metadata, statistics
    with open(bag / "run_0.mcap", "rb") as fh:
        reader_m = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader_m.get_header()
        assert header.profile == "ros2"
        summary = reader_m.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 2 * n
        assert summary.statistics.chunk_count > 1
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == full_definition(schema.name)
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            offers = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert offers[0]["reliability"] == "reliable" and offers[0]["depth"] == 100
        comp = {c.compression for c in summary.chunk_indexes}
        assert comp == {"" if compression == "none" else compression}
        count = 0
        for _schema, channel, message, decoded in reader_m.iter_decoded_messages():
            if channel.topic == "/joint_states":
                k = message.sequence
                assert decoded.position == [k * 1e-6, -k * 1e-9]
                assert message.publish_time == max(0, k * PERIOD_NS - 1000)
            count += 1
        assert count == 2 * n
        records = {m.name: m.metadata for m in reader_m.iter_metadata()}
        assert "dualstage_config" in records and "yaml" in records["dualstage_config"]
        # the rosbag2 record: the bag's metadata (v9) as rosbag2's reader expects it
        meta = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
        on_disk = yaml.safe_load((bag / "metadata.yaml").read_text())
        assert meta == on_disk["rosbag2_bagfile_information"]
        assert meta["version"] == 9 and meta["message_count"] == 2 * n


def test_metadata_yaml_has_every_v9_field(tmp_path: Path) -> None:
    bag = tmp_path / "b"
    _write_bag(bag, 10).close()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    for key in (
        "duration",
        "starting_time",
        "message_count",
        "topics_with_message_count",
        "compression_format",
        "compression_mode",
        "relative_file_paths",
        "files",
        "custom_data",
        "ros_distro",
    ):
        assert key in info, key
    assert info["relative_file_paths"] == ["b_0.mcap"]
    assert info["message_count"] == 20
    assert info["duration"]["nanoseconds"] == 9 * PERIOD_NS + 10_000
    tm = info["topics_with_message_count"][0]["topic_metadata"]
    assert tm["type_description_hash"].startswith("RIHS01_")
    assert isinstance(tm["offered_qos_profiles"], list)


def test_definition_is_built_from_installed_msg_files() -> None:
    text = full_definition(JS)
    own = interface_file(JS).read_text()
    assert text.startswith(own)
    header = interface_file("std_msgs/msg/Header").read_text()
    assert f"{DELIMITER}\nMSG: std_msgs/Header\n{header}" in text
    assert f"{DELIMITER}\nMSG: builtin_interfaces/Time\n" in text
    assert text.count("MSG: ") == 2  # Header, Time: each once
    with pytest.raises(InputError, match=r"no msg/Nope\.msg"):
        full_definition("std_msgs/msg/Nope")


def test_split_by_size_and_duration(tmp_path: Path) -> None:
    w = _write_bag(tmp_path / "s", 3000, chunk_size=4096, max_bag_size=64 * 1024)
    w.close()
    files = sorted((tmp_path / "s").glob("*.mcap"))
    assert len(files) > 2
    with AnyReader([tmp_path / "s"], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 6000
    w2 = _write_bag(tmp_path / "d", 3000, max_bag_duration_s=1.0)
    w2.close()
    info = yaml.safe_load((tmp_path / "d" / "metadata.yaml").read_text())
    files_meta = info["rosbag2_bagfile_information"]["files"]
    assert [f["path"] for f in files_meta] == ["d_0.mcap", "d_1.mcap", "d_2.mcap"]
    assert all(f["duration"]["nanoseconds"] < 1_000_000_000 for f in files_meta)
    assert sum(f["message_count"] for f in files_meta) == 6000
    assert [m.log_time_ns for m in iter_messages(tmp_path / "d", ["joint_states"])] == [
        k * PERIOD_NS for k in range(3000)
    ]
    assert read_config_yaml(tmp_path / "d") is not None


def test_bad_writer_arguments_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="compression"):
        BagWriter(tmp_path / "x", compression="gzip")
    with pytest.raises(ConfigurationError, match="chunk_interval_s"):
        BagWriter(tmp_path / "y", chunk_interval_s=0.0)
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "f").write_text("x")
    with pytest.raises(ConfigurationError, match="expected a new directory"):
        BagWriter(tmp_path / "z")
    w = BagWriter(tmp_path / "w")
    with pytest.raises(ConfigurationError, match="declared"):
        w.write("/nope", b"\x00\x01\x00\x00", 0)
    w.close()


def test_recover_truncated_file_keeps_complete_chunks(tmp_path: Path) -> None:
    bag = tmp_path / "crash"
    w = _write_bag(bag, 2000, chunk_size=8 * 1024)
    w.flush()
    mcap_file = bag / "crash_0.mcap"
    # a process killed here leaves: the complete chunks, a partial one, no summary/metadata.yaml
    data = mcap_file.read_bytes()
    shutil.rmtree(bag)
    bag.mkdir()
    cut = int(len(data) * 0.7)
    (bag / "crash_0.mcap").write_bytes(data[:cut])
    info = bag_info(bag)
    assert not info.complete and info.errors
    readable = info.message_count
    assert 0.6 * 4000 < readable < 0.7 * 4000
    recover(bag)
    assert (bag / "crash_0.mcap.damaged").is_file()
    with AnyReader([bag], default_typestore=TS) as reader:
        got = [(c.topic, t) for c, t, _ in reader.messages()]
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert len(got) == readable == sum(counts.values())
    js_times = [t for topic, t in got if topic == "/joint_states"]
    assert js_times == [k * PERIOD_NS for k in range(len(js_times))]  # a gap-free prefix
    assert bag_info(bag).complete
    assert read_config_yaml(bag) is not None


def test_cdr_codec_matches_rosbags() -> None:
    raw = _js(1234)
    msg = decode_joint_state(raw)
    assert msg.stamp_ns == 1234 * PERIOD_NS and msg.name == ("coarse", "fine")
    assert encode_joint_state(msg.stamp_ns, msg.name, msg.position, [], msg.effort) == raw
    arr = decode_float64_multi_array(_cmd(7))
    assert arr.dims == (("u1,u2", 2, 2),) and arr.data.tolist() == [
        math.sin(0.7),
        math.cos(0.7),
    ]
    assert encode_float64_multi_array(arr.data, "u1,u2") == _cmd(7)


def test_load_run_pairs_state_reference_and_command(tmp_path: Path) -> None:
    bag = tmp_path / "r"
    w = BagWriter(bag)
    q = [qos_profile(depth=100)]
    for t, tp in (("/joint_states", JS), ("/reference", JS), ("/command", FMA)):
        w.add_topic(t, tp, q)
    w.add_topic("/controller_state", FMA, q)
    n = 400
    for k in range(n):
        t = k * PERIOD_NS
        w.write("/reference", encode_joint_state(t, ["endpoint"], [1e-5 * k], [1e-2], [0.5]), t)
        w.write(
            "/joint_states", encode_joint_state(t, ["coarse", "fine"], [1e-5 * k, 0], [], []), t
        )
        if k == 5:  # a lockstep re-publish of the same state: must count once
            w.write("/joint_states", encode_joint_state(t, ["coarse", "fine"], [9.9, 0], [], []), t)
        w.write("/command", encode_float64_multi_array([0.1 * (k % 10), -0.2], "u1,u2"), t)
        w.write("/controller_state", encode_float64_multi_array([k, 2 * k], "e,s1"), t)
    w.close()
    run = load_run(bag)
    assert len(run) == n
    assert np.array_equal(run.t, (np.arange(n) * PERIOD_NS) * 1e-9)  # t_k = k * period_ns * 1e-9
    assert np.allclose(run.y1, 1e-5 * np.arange(n)) and run.y1[5] == pytest.approx(5e-5)
    assert np.allclose(run.yr, 1e-5 * np.arange(n))
    assert np.allclose(run.vr, 1e-2) and np.allclose(run.ar, 0.5)
    assert np.allclose(run.u[:, 0], 0.1 * (np.arange(n) % 10)) and np.allclose(run.u[:, 1], -0.2)
    assert run.internal_labels == ("e", "s1")
    assert run.internals is not None and np.allclose(run.internals[:, 1], 2 * np.arange(n))
    assert "alpha" not in run.info  # no configuration stored in this bag
    metrics = compute_metrics(run).to_dict()
    assert metrics["samples"] == n
    assert metrics["max_abs_error_m"] == pytest.approx(0.0, abs=1e-12)


def test_load_run_propagates_reference_in_realtime_bags(tmp_path: Path) -> None:
    bag = tmp_path / "rt"
    w = BagWriter(bag)
    w.add_topic("/joint_states", JS)
    w.add_topic("/reference", JS)
    w.add_topic("/command", FMA)
    # reference at 0, 2, 4 ms; states at 1, 3, 5 ms (not aligned)
    for k in range(3):
        t = 2 * k * PERIOD_NS
        w.write("/reference", encode_joint_state(t, ["endpoint"], [0.0], [1.0], [2.0]), t)
        ts = t + PERIOD_NS
        w.write("/joint_states", encode_joint_state(ts, ["coarse", "fine"], [0, 0], [], []), ts)
    w.close()
    run = load_run(bag)
    dt = 1e-3
    assert np.allclose(run.yr, 1.0 * dt + 0.5 * 2.0 * dt * dt)
    assert np.allclose(run.vr, 1.0 + 2.0 * dt)
    assert np.all(run.u == 0.0)


def test_load_run_needs_the_contract_topics(tmp_path: Path) -> None:
    bag = tmp_path / "e"
    w = BagWriter(bag)
    w.add_topic("/command", FMA)
    w.write("/command", _cmd(0), 0)
    w.close()
    with pytest.raises(InputError, match="joint_states and reference"):
        load_run(bag)
    with pytest.raises(InputError, match="no such bag"):
        bag_info(tmp_path / "missing")


def test_load_run_pairs_by_publication_order_when_delivery_reorders(tmp_path: Path) -> None:
    """Topics reach the recorder out of order (composed runs, a busy recorder): the command of
    state k is logged after state k+1. The senders' publish times give the pairing."""
    bag = tmp_path / "reordered"
    w = BagWriter(bag)
    for t, tp in (("/joint_states", JS), ("/reference", JS), ("/command", FMA)):
        w.add_topic(t, tp)
    w.add_topic("/controller_state", FMA)
    n = 50
    pub = lambda k, j: 10**9 + k * PERIOD_NS + j * 1000  # noqa: E731 - publish time of step k
    for k in range(n):
        t = k * PERIOD_NS
        w.write(
            "/joint_states", encode_joint_state(t, ["coarse", "fine"], [k, 0], [], []), t, pub(k, 0)
        )
        w.write("/reference", encode_joint_state(t, ["endpoint"], [k], [0], [0]), t, pub(k, 0))
        if k:  # the answers to state k-1 are delivered after state k
            w.write("/command", encode_float64_multi_array([k - 1, 0], "u1,u2"), t, pub(k - 1, 1))
            w.write(
                "/controller_state", encode_float64_multi_array([-(k - 1)], "x"), t, pub(k - 1, 2)
            )
    w.close()
    run = load_run(bag)
    assert np.array_equal(run.u[: n - 1, 0], np.arange(n - 1))
    assert run.internals is not None
    assert np.array_equal(run.internals[: n - 1, 0], -np.arange(n - 1))
