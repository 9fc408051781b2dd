"""dualstage_ros.liveview (ROS-free logic of the live_view node): channels, schemas, decimation,
derived channels, parameter names and values; the shipped Foxglove layout. No rclpy here."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic
from numpy.testing import assert_allclose

from dualstage_ros import liveview
from dualstage_ros.bag.cdr import (
    encode_float64,
    encode_float64_multi_array,
    encode_joint_state,
)
from dualstage_ros.bag.msgdefs import full_definition
from dualstage_ros.core.controller import INTERNAL_LABELS
from dualstage_ros.core.errors import ConfigurationError, InputError

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "foxglove" / "dualstage_live.json"


def _command(u1: float, u2: float, stamp_ns: int) -> bytes:
    """A contract ``command`` payload with the echoed stamp in dim[1] (as the controller)."""
    from dualstage_ros.bag.cdr import _Writer

    w = _Writer()
    w.u32(2)
    for label, size, stride in (("u1,u2", 2, 2), ("stamp", *divmod(stamp_ns, 1_000_000_000))):
        w.string(label)
        w.u32(size)
        w.u32(stride)
    w.u32(0)
    w.f64_seq([u1, u2])
    return w.done()


def test_contract_channels_are_cdr_with_full_ros2msg_schemas() -> None:
    chans = liveview.contract_channels("/")
    topics = [c.topic for c in chans]
    assert topics == [
        "/joint_states",
        "/reference",
        "/command",
        "/controller_state",
        "/goal",
        "/clock",
        "/diagnostics",
    ]
    for c, t in zip(chans, liveview.CONTRACT_TOPICS, strict=True):
        assert c.encoding == "cdr" and c.schema_encoding == "ros2msg"
        assert c.schema_name == t.msgtype and c.schema_name.count("/") == 2
        assert c.schema.decode() == full_definition(t.msgtype)
    js = chans[0].schema.decode()
    assert "MSG: std_msgs/Header" in js and "MSG: builtin_interfaces/Time" in js
    assert [c.high_rate for c in chans] == [True, True, True, True, False, True, False]


def test_namespace_resolves_relative_topics_only() -> None:
    chans = {c.topic for c in liveview.contract_channels("/axis_x")}
    assert {"/axis_x/joint_states", "/axis_x/command", "/clock", "/diagnostics"} <= chans
    derived = liveview.derived_channels("/axis_x/")
    assert derived["error"].topic == "/axis_x/live/error"


def test_advertised_schemas_decode_the_contract_payloads() -> None:
    """What a client does: build a decoder from the advertised schema text, decode our bytes."""
    by_topic = {c.topic: c for c in liveview.contract_channels()}

    def decode(topic: str, data: bytes) -> object:
        c = by_topic[topic]
        return generate_dynamic(c.schema_name, c.schema.decode())[c.schema_name](data)

    js = decode(
        "/joint_states",
        encode_joint_state(
            1_500_000_123, ["coarse", "fine"], [1e-3, 2e-6], [0.1, 0.0], [0.5, -0.25]
        ),
    )
    assert js.header.stamp.sec == 1 and js.header.stamp.nanosec == 500_000_123  # type: ignore[attr-defined]
    assert js.name == ["coarse", "fine"]  # type: ignore[attr-defined]
    assert_allclose(js.position, [1e-3, 2e-6])  # type: ignore[attr-defined]
    cmd = decode("/command", _command(0.3, -0.7, 42))
    assert_allclose(cmd.data, [0.3, -0.7])  # type: ignore[attr-defined]
    assert cmd.layout.dim[1].label == "stamp" and cmd.layout.dim[1].stride == 42  # type: ignore[attr-defined]
    assert decode("/goal", encode_float64(0.005)).data == 0.005  # type: ignore[attr-defined]


def test_derived_channels_are_json_with_a_jsonschema() -> None:
    d = liveview.derived_channels()
    assert set(d) == {"error", "fine_stroke", "perturbation"}
    for c in d.values():
        assert c.encoding == "json" and c.schema_encoding == "jsonschema"
        schema = json.loads(c.schema)
        assert schema["type"] == "object" and "header" in schema["properties"]
        assert c.topic.startswith("/live/")


def test_decimator_keeps_every_nth_from_the_first() -> None:
    d1 = liveview.Decimator(1)
    assert all(d1.take() for _ in range(10))
    d3 = liveview.Decimator(3)
    assert [d3.take() for _ in range(9)] == [True, False, False] * 3
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigurationError, match="decimation"):
            liveview.Decimator(bad)  # type: ignore[arg-type]


def _js(stamp: int, y1: float, y2: float, u: tuple[float, float] = (0.1, -0.2)) -> bytes:
    return encode_joint_state(stamp, ["coarse", "fine"], [y1, y2], [0.0, 0.0], list(u))


def _ref(stamp: int, p: float, v: float = 0.0, a: float = 0.0) -> bytes:
    return encode_joint_state(stamp, ["endpoint"], [p], [v], [a])


def _messages(
    schema_key: str, out: list[tuple[str, dict[str, object], int]]
) -> list[dict[str, object]]:
    props = json.loads(liveview.derived_channels()[schema_key].schema)["properties"]
    msgs = [m for k, m, _ in out if k == schema_key]
    for m in msgs:
        assert set(m) <= set(props), set(m) - set(props)
        json.loads(liveview.json_bytes(m))  # valid JSON
    return msgs


def test_error_uses_the_reference_of_the_same_stamp() -> None:
    d = liveview.DerivedChannels()
    assert _messages("error", d.on_joint_states(_js(0, 1e-3, 0.0))) == []  # no reference yet
    d.on_reference(_ref(1_000_000, 2.0e-3))
    d.on_reference(_ref(2_000_000, 2.5e-3))  # ahead of time (realtime trajectory node)
    out = d.on_joint_states(_js(1_000_000, 1.9e-3, 0.05e-3, (0.5, -0.25)))
    (err,) = _messages("error", out)
    assert err["ref_exact"] is True
    assert_allclose(err["e_um"], (1.9e-3 + 0.05e-3 - 2.0e-3) * 1e6, rtol=1e-12)  # -50 um
    assert_allclose(err["y_um"], 1950.0, rtol=1e-12)
    (fine,) = _messages("fine_stroke", out)
    assert_allclose([fine["y2_um"], fine["u1"], fine["u2"]], [50.0, 0.5, -0.25], rtol=1e-12)
    assert err["header"] == {"stamp": {"sec": 0, "nsec": 1_000_000}, "frame_id": ""}


def test_error_propagates_the_newest_reference_when_the_stamp_has_none() -> None:
    d = liveview.DerivedChannels()
    d.on_reference(_ref(1_000_000_000, 1e-3, v=0.02, a=-4.0))
    (err,) = _messages("error", d.on_joint_states(_js(1_010_000_000, 0.0, 0.0)))
    dt = 0.01
    yr = 1e-3 + 0.02 * dt - 0.5 * 4.0 * dt * dt  # second-order Taylor, as the controller
    assert err["ref_exact"] is False
    assert_allclose(err["y_ref_um"], yr * 1e6, rtol=1e-12)


def test_reference_window_is_bounded() -> None:
    d = liveview.DerivedChannels(reference_window=5)
    for k in range(50):
        d.on_reference(_ref(k, k * 1e-6))
    assert len(d._refs) == 5
    assert d.reference_at(49) == (49e-6, True)
    ref = d.reference_at(3)
    assert ref is not None and ref[1] is False  # dropped from the window: propagated


def test_perturbation_by_label_with_the_stamp_of_the_newest_command() -> None:
    d = liveview.DerivedChannels()
    values = [float(i) for i in range(len(INTERNAL_LABELS))]
    label = ",".join(INTERNAL_LABELS)
    d.on_command(_command(0.1, 0.2, 7_000_000))
    (msg,) = _messages(
        "perturbation", d.on_controller_state(encode_float64_multi_array(values, label))
    )
    for name in ("psi_hat1", "psi_hat2", "psi_raw1", "psi_raw2"):
        assert msg[name] == values[INTERNAL_LABELS.index(name)]
    assert msg["header"]["stamp"] == {"sec": 0, "nsec": 7_000_000}  # type: ignore[index]
    with pytest.raises(InputError, match="psi_hat1"):
        d.on_controller_state(encode_float64_multi_array([1.0, 2.0], "e,e1"))


def test_malformed_payloads_raise_input_error() -> None:
    d = liveview.DerivedChannels()
    with pytest.raises(InputError):
        d.on_joint_states(b"\x00\x01\x00\x00\x01")
    with pytest.raises(InputError, match="expected 2"):
        d.on_joint_states(encode_joint_state(0, ["coarse"], [0.0]))
    with pytest.raises(InputError, match="expected 1"):
        d.on_reference(encode_joint_state(0, ["a", "b"], [0.0, 1.0]))


def test_json_bytes_writes_non_finite_as_null() -> None:
    assert json.loads(liveview.json_bytes({"e_um": float("nan"), "y_um": 1.0})) == {
        "e_um": None,
        "y_um": 1.0,
    }


def test_parameter_names_as_foxglove_bridge() -> None:
    q = liveview.qualified_parameter("/pcsmc_controller", "lambda_end")
    assert q == "/pcsmc_controller.lambda_end"
    assert liveview.qualified_parameter("pcsmc_controller", "observer.q_order") == (
        "/pcsmc_controller.observer.q_order"
    )
    assert liveview.split_parameter(q, "/pcsmc_controller") == "lambda_end"
    for bad in ("/stage_simulator.x", "/pcsmc_controller.", "lambda_end"):
        with pytest.raises(InputError, match="expected a name"):
            liveview.split_parameter(bad, "/pcsmc_controller")


@pytest.mark.parametrize(
    ("kind", "value", "expected"),
    [
        ("double", 500, 500.0),
        ("double", 0.25, 0.25),
        ("integer", 20, 20),
        ("integer", 20.0, 20),
        ("bool", True, True),
        ("string", "dual", "dual"),
        ("double_array", [1, 2.5], [1.0, 2.5]),
    ],
)
def test_coerce_parameter_accepts_the_declared_kind(
    kind: str, value: object, expected: object
) -> None:
    got = liveview.coerce_parameter(kind, value, "/c.x")
    assert got == expected and type(got) is type(expected)


@pytest.mark.parametrize(
    ("kind", "value"),
    [
        ("double", "1.0"),
        ("double", True),
        ("integer", 2.5),
        ("bool", 1),
        ("string", 3),
        ("double_array", 1.0),
        ("byte_array", [1]),
    ],
)
def test_coerce_parameter_refuses_other_kinds_naming_the_parameter(
    kind: str, value: object
) -> None:
    with pytest.raises(InputError, match=re.escape("'/c.x'")):
        liveview.coerce_parameter(kind, value, "/c.x")


def _layout_paths(node: object) -> list[str]:
    out: list[str] = []
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "value" and isinstance(v, str) and v.startswith("/"):
                out.append(v)
            else:
                out.extend(_layout_paths(v))
    elif isinstance(node, list):
        for v in node:
            out.extend(_layout_paths(v))
    return out


def test_layout_plots_only_channels_and_fields_the_view_serves() -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]
    assert {"Parameters!params"} <= set(panels)
    mosaic = json.dumps(doc["layout"])
    for pid in panels:
        assert f'"{pid}"' in mosaic, f"panel {pid} is not placed in the layout"
    paths = _layout_paths(panels)
    assert len(paths) >= 8
    contract = {c.topic: c for c in liveview.contract_channels()}
    derived = {c.topic: c for c in liveview.derived_channels().values()}
    plotted = set()
    for path in paths:
        topic, _, field = path.partition(".")
        plotted.add(topic)
        name = re.sub(r"\[\d+\]$", "", field)
        if topic in derived:
            assert name in json.loads(derived[topic].schema)["properties"], path
        else:
            assert topic in contract, path
            first = contract[topic].schema.decode().split("=" * 80)[0]
            assert re.search(rf"^\S+\s+{name}\b", first, re.M), path
    # e, y2, u1/u2 and the reference are plotted
    assert {"/live/error", "/live/fine_stroke", "/joint_states", "/reference"} <= plotted
    for needed in ("/joint_states.effort[0]", "/joint_states.effort[1]", "/reference.position[0]"):
        assert needed in paths


def test_fast_parsers_agree_with_the_bag_codec() -> None:
    from dualstage_ros.bag.cdr import decode_float64_multi_array, decode_joint_state

    for names, pos, vel, eff in (
        (["coarse", "fine"], [1e-3, -2e-6], [0.1, 0.0], [0.5, -0.25]),
        (["endpoint"], [0.005], [], [3.5]),
        (["a_longer_joint_name_x"], [], [], []),
    ):
        data = encode_joint_state(-1_999_999_999, names, pos, vel, eff, frame_id="base")
        ref = decode_joint_state(data)
        stamp, p, v, e = liveview.parse_joint_state(data)
        assert stamp == ref.stamp_ns
        assert (list(p), list(v), list(e)) == (
            list(ref.position),
            list(ref.velocity),
            list(ref.effort),
        )
    cs = encode_float64_multi_array([1.0, 2.0, 3.0], "e,e1,s1")
    dims, values = liveview.parse_multi_array(cs)
    ref_cs = decode_float64_multi_array(cs)
    assert [(d[0].decode(), d[1], d[2]) for d in dims] == list(ref_cs.dims)
    assert list(values) == list(ref_cs.data)
    dims, values = liveview.parse_multi_array(_command(0.25, -0.5, 3_000_000_007))
    assert dims[1] == (b"stamp", 3, 7) and values == (0.25, -0.5)


@pytest.mark.parametrize("cut", [3, 8, 13, 20, 40])
def test_fast_parsers_refuse_truncated_payloads(cut: int) -> None:
    data = encode_joint_state(5, ["coarse", "fine"], [1.0, 2.0], [0.0, 0.0], [0.1, 0.2])
    with pytest.raises(InputError):
        liveview.parse_joint_state(data[:cut])
    with pytest.raises(InputError):
        liveview.parse_multi_array(_command(0.1, 0.2, 5)[:cut])


def test_json_bytes_round_trips_the_derived_messages() -> None:
    d = liveview.DerivedChannels()
    d.on_reference(_ref(10, 1e-3, 0.5, -2.0))
    for _, msg, _ in d.on_joint_states(_js(11, 0.7e-3, 1.1e-6)):
        assert json.loads(liveview.json_bytes(msg)) == msg


def test_log_rate_limit_bounds_a_flood_and_reports_what_it_dropped() -> None:
    import logging
    import math

    from dualstage_ros.liveview import LogRateLimit

    now = [0.0]
    lim = LogRateLimit(burst=3, interval_s=10.0, clock=lambda: now[0])

    def rec(name: str, msg: str = "bad request") -> logging.LogRecord:
        return logging.LogRecord(name, logging.ERROR, __file__, 1, msg, (), None)

    passed = [lim.filter(rec("foxglove.ws")) for _ in range(1000)]
    assert sum(passed) == 3 and passed[:3] == [True] * 3  # the first burst, then nothing
    assert lim.filter(rec("other"))  # per logger: another logger has its own budget
    assert lim.dropped == 997
    now[0] = 10.0  # the next window: lets through again, saying how many were dropped
    r = rec("foxglove.ws", "bad request %s")
    r.args = ("x",)
    assert lim.filter(r)
    assert r.getMessage() == "bad request x (997 similar messages suppressed)"
    with pytest.raises(ConfigurationError, match="burst"):
        LogRateLimit(burst=0)
    with pytest.raises(ConfigurationError, match="interval_s"):
        LogRateLimit(interval_s=math.inf)
