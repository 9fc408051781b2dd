"""Tests of dualstage_ros.diagnostics: loop statistics, the status builder, and a live publisher."""

from __future__ import annotations

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from dualstage_ros.diagnostics import (
    Level,
    LoopStats,
    NodeHealth,
    build_array,
    health_status,
    status_level,
    status_values,
)

MS = 1_000_000


def test_loop_stats_rate_misses_and_latency_window() -> None:
    st = LoopStats()
    empty = st.snapshot(0)
    assert math.isnan(empty.rate_hz) and empty.ticks == 0 and empty.miss_fraction == 0.0
    # 1 kHz for 100 ms, every 10th period missed, latency k % 10 * 0.1 ms
    for k in range(101):
        st.tick(k * MS)
        if k % 10 == 9:
            st.miss()
        st.latency((k % 10) * MS // 10)
    w = st.snapshot(100 * MS)
    assert w.rate_hz == pytest.approx(101 / 0.1)
    assert (w.ticks, w.misses, w.window_ticks, w.window_misses) == (101, 10, 101, 10)
    assert w.miss_fraction == pytest.approx(10 / 101)
    assert w.latency_p50_ms == pytest.approx(0.4)
    assert w.latency_p99_ms == pytest.approx(0.9)
    assert w.latency_max_ms == pytest.approx(0.9)
    # the next window starts at the snapshot: 50 ticks in 100 ms -> 500 Hz; totals accumulate
    for k in range(50):
        st.tick(100 * MS + (k + 1) * 2 * MS)
    w2 = st.snapshot(200 * MS)
    assert w2.rate_hz == pytest.approx(500.0)
    assert (w2.ticks, w2.misses, w2.window_ticks, w2.window_misses) == (151, 10, 50, 0)
    assert math.isnan(w2.latency_p50_ms)


def test_loop_stats_latency_buffer_is_bounded() -> None:
    st = LoopStats()
    for k in range(100_000):
        st.latency(k)
    assert len(st._lat) <= 20_000
    st.tick(0)
    assert st.snapshot(MS).latency_p50_ms < 0.02


def _window(misses: int = 0) -> LoopStats:
    st = LoopStats()
    for k in range(11):
        st.tick(k * MS)
    st.miss(misses)
    return st


def test_health_status_keys_and_ok_level() -> None:
    health = NodeHealth(
        loop=_window(misses=1).snapshot(10 * MS),
        expected_rate_hz=1000.0,
        watchdog_trips=2,
        watchdog_expired=False,
        saturation_fraction=0.25,
        stroke_use=0.5,
        estop="",
        refused={"not finite": 3},
        dropped_samples=4,
        driver_status={"kind": "sim", "fine_at_limit": "False"},
        extra={"mode": "realtime"},
    )
    st = health_status("/stage_simulator", health, hardware_id="axis0")
    assert status_level(st) is Level.OK and st.message == "ok"
    assert st.name == "/stage_simulator" and st.hardware_id == "axis0"
    v = status_values(st)
    assert float(v["loop_rate_hz"]) == pytest.approx(1100.0)
    assert v["ticks"] == "11" and v["deadline_misses"] == "1"
    assert float(v["deadline_miss_fraction"]) == pytest.approx(1 / 11, rel=1e-5)
    assert v["expected_rate_hz"] == "1000"
    assert v["watchdog_trips"] == "2" and v["watchdog_expired"] == "False"
    assert v["saturation_fraction"] == "0.25" and v["stroke_use"] == "0.5"
    assert v["estop"] == "" and v["refused.not finite"] == "3" and v["dropped_samples"] == "4"
    assert v["driver.kind"] == "sim" and v["driver.fine_at_limit"] == "False"
    assert v["mode"] == "realtime"
    assert "latency_p50_ms" not in v  # no latency samples: key absent, not "nan"


@pytest.mark.parametrize(
    ("health", "level", "text"),
    [
        (NodeHealth(estop="operator"), Level.ERROR, "emergency stop: operator"),
        (NodeHealth(errors=["driver read failed"]), Level.ERROR, "driver read failed"),
        (NodeHealth(watchdog_expired=True), Level.WARN, "watchdog expired"),
        (NodeHealth(refused_in_window=5), Level.WARN, "5 input(s) refused"),
        (NodeHealth(warnings=["deadline misses 2 %"]), Level.WARN, "deadline misses 2 %"),
        (NodeHealth(estop=""), Level.OK, "ok"),
    ],
)
def test_health_levels(health: NodeHealth, level: Level, text: str) -> None:
    st = health_status("/n", health)
    assert status_level(st) is level
    assert text in st.message


def test_build_array_round_trips_through_serialization() -> None:
    from rclpy.serialization import deserialize_message, serialize_message

    arr = build_array([health_status("/a", NodeHealth(watchdog_trips=1, estop="x"))])
    back = deserialize_message(serialize_message(arr), DiagnosticArray)
    assert len(back.status) == 1
    assert status_level(back.status[0]) is Level.ERROR
    assert status_values(back.status[0])["watchdog_trips"] == "1"


@pytest.mark.ros
def test_publisher_publishes_on_wall_time_even_on_sim_time() -> None:
    """A node on sim time with no /clock still publishes /diagnostics at the wall-clock rate."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from dualstage_ros.diagnostics import DiagnosticsPublisher

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=71)
    try:
        node = rclpy.create_node(
            "diag_src",
            context=ctx,
            parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)],
        )
        sink = rclpy.create_node("diag_sink", context=ctx)
        got: list[DiagnosticArray] = []
        sink.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
        calls = [0]

        def collect() -> list[object]:
            calls[0] += 1
            if calls[0] == 3:
                raise RuntimeError("boom")
            return [health_status(node.get_fully_qualified_name(), NodeHealth(watchdog_trips=7))]

        pub = DiagnosticsPublisher(node, collect, rate_hz=20.0)  # type: ignore[arg-type]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(sink)
        t_end = time.monotonic() + 10.0
        while len(got) < 5 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert len(got) >= 5, f"only {len(got)} diagnostics received"
        first = got[0].status[0]
        assert first.name == "/diag_src"
        assert status_values(first)["watchdog_trips"] == "7"
        failed = [a.status[0] for a in got if status_level(a.status[0]) is Level.ERROR]
        assert failed and "boom" in failed[0].message
        assert pub.published >= 5
        pub.destroy()
        ex.shutdown()
        node.destroy_node()
        sink.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_publisher_refuses_bad_rate() -> None:
    from dualstage_ros.core.errors import ConfigurationError
    from dualstage_ros.diagnostics import DiagnosticsPublisher

    with pytest.raises(ConfigurationError, match="rate_hz"):
        DiagnosticsPublisher(None, list, rate_hz=0.0)  # type: ignore[arg-type]
