"""core.replay: the offline loop with a run's recorded timing."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.errors import InputError
from dualstage_ros.core.replay import replay
from dualstage_ros.core.simulate import simulate
from dualstage_ros.core.timing import DelayConfig, LateTicks

CONFIG = Path(__file__).resolve().parents[1] / "config" / "realtime_1khz.yaml"


def test_on_time_replay_is_the_lockstep_loop() -> None:
    cfg = load_sim_config(CONFIG)
    sim = simulate(cfg)
    n = len(sim)
    rep = replay(cfg, np.arange(n), np.arange(n))
    assert_allclose(rep.y1, sim.y1, atol=1e-12)
    assert_allclose(rep.y2, sim.y2, atol=1e-12)
    assert_allclose(rep.u, sim.u, atol=1e-12)


def test_late_ticks_replay_the_delay_model_of_simulate() -> None:
    """The seeded late-tick model of ``core.simulate`` (each late tick integrates 3 periods)
    replayed from its schedule gives the same samples."""
    base = load_sim_config(CONFIG)
    delay = DelayConfig(late_tick_probability=0.1, late_tick_periods=3, seed=7)
    cfg = dataclasses.replace(base, delay=delay)
    sim = simulate(cfg)
    n = len(sim)
    late = LateTicks(delay)
    k = [0]
    while True:
        nxt = k[-1] + late.next()
        if nxt >= n:
            break
        k.append(nxt)
    ks = np.array(k)
    assert len(ks) < n  # some ticks were late
    rep = replay(cfg, ks, np.arange(len(ks)))
    assert_allclose(rep.y1, sim.y1[ks], atol=1e-12)
    assert_allclose(rep.y2, sim.y2[ks], atol=1e-12)


def test_a_late_answer_costs_what_the_horizon_does_not_cover() -> None:
    cfg = load_sim_config(CONFIG)
    sim = simulate(cfg)
    n = len(sim)
    k_sw = round(sim.info["t_switch_s"] / cfg.dt)
    arrival = np.arange(n)
    arrival[k_sw] = k_sw + 1  # the answer at the switch reached the stage a tick late
    late = replay(cfg, np.arange(n), arrival)
    never = arrival.copy()
    never[k_sw] = -1  # never arrived: the previous command's pairs are played
    lost = replay(cfg, np.arange(n), never)
    e0 = float(np.max(np.abs(sim.error)))
    # the horizon pair planned for that period is applied: the run is no longer the lockstep
    # one, but within a fraction of a micrometre of it
    for run in (late, lost):
        assert 0.0 < float(np.max(np.abs(run.y - sim.y))) < 1e-6
        assert float(np.max(np.abs(run.error))) < e0 + 1e-6


def test_bad_schedules_are_refused() -> None:
    cfg = load_sim_config(CONFIG)
    with pytest.raises(InputError, match="increasing"):
        replay(cfg, np.array([0, 2, 1]), np.array([0, 1, 2]))
    with pytest.raises(InputError, match="before its sample"):
        replay(cfg, np.array([0, 1, 2]), np.array([0, 0, 2]))
    with pytest.raises(InputError, match="one arrival per sample"):
        replay(cfg, np.array([0, 1]), np.array([0]))
