"""core.layouts: the rate each layout holds, the recommended layout and configuration."""

from __future__ import annotations

import pytest

from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.layouts import (
    HELD_RATE_HZ,
    REFUSE_FACTOR,
    LayoutCheck,
    check_realtime_layout,
    recommended_config,
    recommended_layout,
)


def test_recommended_layout_and_config_by_rate() -> None:
    assert recommended_layout(500.0) == "separate"
    assert recommended_layout(1000.0) == "stage+controller"
    assert recommended_layout(2000.0) == "stage+controller"
    assert recommended_config(500.0) == "realtime_500hz.yaml"
    assert recommended_config(1000.0) == "realtime_1khz.yaml"


@pytest.mark.parametrize("layout", sorted(HELD_RATE_HZ))
def test_each_layout_ok_warned_refused_at_its_bounds(layout: str) -> None:
    held = HELD_RATE_HZ[layout]
    assert check_realtime_layout(held, layout).check is LayoutCheck.OK
    warn = check_realtime_layout(held * 1.5, layout)
    assert warn.check is LayoutCheck.WARN and f"holds {held:g} Hz" in warn.reason
    refuse = check_realtime_layout(held * REFUSE_FACTOR * 1.01, layout)
    assert refuse.check is LayoutCheck.REFUSE


def test_the_reason_names_a_layout_that_holds_the_rate() -> None:
    v = check_realtime_layout(600.0, "separate")
    assert v.check is LayoutCheck.WARN and "use the layout stage+controller" in v.reason
    assert check_realtime_layout(1000.0, "separate").check is LayoutCheck.REFUSE


def test_bad_input_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="layout = 'two'"):
        check_realtime_layout(500.0, "two")
    with pytest.raises(ConfigurationError, match="control_rate_hz"):
        check_realtime_layout(float("nan"), "separate")


def test_composed_roles() -> None:
    from dualstage_ros.nodes.composed import parse_roles

    assert parse_roles("all") == ("trajectory", "controller", "stage")
    assert parse_roles("stage+controller") == ("controller", "stage")
    assert parse_roles("stage+excitation") == ("stage", "excitation")  # identify --run
    with pytest.raises(ConfigurationError, match="excitation with controller"):
        parse_roles("stage+controller+excitation")
    with pytest.raises(ConfigurationError, match="--nodes = 'stage\\+planner'"):
        parse_roles("stage+planner")
