"""Robustness sweep: the batch equals the scalar simulator member by member; spread of plants."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.metrics import compute_metrics
from dualstage_ros.core.simulate import SimConfig, simulate
from dualstage_ros.core.spec import replace_flat
from dualstage_ros.core.sweep import SweepConfig, format_sweep, member_plants, run_sweep


def _cfg() -> SimConfig:
    base = SimConfig()
    ctrl = replace_flat(
        base.controller,
        {"observer.q_cutoff_hz": 300.0},
    )
    return dataclasses.replace(base, control_rate_hz=5000.0, controller=ctrl, tail_s=0.05)


def test_batch_members_equal_the_scalar_simulation_of_their_plant() -> None:
    cfg = _cfg()
    sweep = SweepConfig(size=12, seed=7)
    result = run_sweep(cfg, sweep)
    plants = member_plants(cfg, sweep)
    assert plants[0] == cfg.plant  # member 0: the scenario itself
    for i in (0, 2, 5, 11):  # nominal, two corners, one random member
        scalar = simulate(dataclasses.replace(cfg, plant=plants[i]))
        batch = result.runs[i]
        assert np.array_equal(batch.t, scalar.t)
        assert np.array_equal(batch.yr, scalar.yr)
        assert np.max(np.abs(batch.y1 - scalar.y1)) < 1e-12
        assert np.max(np.abs(batch.y2 - scalar.y2)) < 1e-12
        assert np.max(np.abs(batch.u - scalar.u)) < 1e-9
        m = compute_metrics(scalar)
        assert result.metrics[i].max_abs_error_m == pytest.approx(m.max_abs_error_m, rel=1e-6)


def test_members_span_the_requested_mismatch_and_are_reproducible() -> None:
    cfg = _cfg()
    sweep = SweepConfig(size=40, seed=3)
    plants = member_plants(cfg, sweep)
    assert plants == member_plants(cfg, sweep)
    b1 = np.array([p.coarse.b for p in plants]) / cfg.plant.coarse.b
    a2 = np.array([p.fine.a for p in plants]) / cfg.plant.fine.a
    assert b1.min() == pytest.approx(0.7) and b1.max() == pytest.approx(1.3)
    assert a2.min() == pytest.approx(0.7) and a2.max() == pytest.approx(1.3)
    coul = np.array([p.perturbation.coarse.friction.coulomb for p in plants])
    base_coul = cfg.plant.perturbation.coarse.friction.coulomb
    assert coul.max() == pytest.approx(2.0 * base_coul) and coul.min() >= base_coul
    freqs = {p.perturbation.fine.sine.frequency_hz for p in plants}
    assert len(freqs) > 20  # disturbances varied
    other = member_plants(cfg, SweepConfig(size=40, seed=4))
    assert other[:9] == plants[:9] and other[9:] != plants[9:]  # corners fixed, draws seeded


def test_summary_reports_median_and_worst_with_the_member() -> None:
    result = run_sweep(_cfg(), SweepConfig(size=16))
    d = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert d["size"] == 16
    for key in ("max_abs_error_m", "settle_time_s", "max_abs_fine_m", "saturation_fraction"):
        assert key in d["median"] and key in d["worst"]
    col = result.column("max_abs_error_m")
    assert d["median"]["max_abs_error_m"] == pytest.approx(float(np.median(col)))
    worst = d["worst"]["max_abs_error_m"]
    assert worst["value"] == pytest.approx(float(col.max()))
    # the nominal member is far better than the worst corner (b1 - 30 % cannot follow alpha=0.9)
    assert result.metrics[0].max_abs_error_m < 0.01 * worst["value"]
    assert worst["factors"]["b1"] == pytest.approx(0.7)
    assert "median" in format_sweep(result) and "worst" in format_sweep(result)


def test_bad_sweep_config_is_refused_naming_the_field() -> None:
    with pytest.raises(ConfigurationError, match="b_mismatch"):
        SweepConfig(b_mismatch=1.5)
    with pytest.raises(ConfigurationError, match="size"):
        SweepConfig(size=0)
