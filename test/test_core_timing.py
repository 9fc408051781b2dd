"""Realtime timing in the core (issue 8): the command horizon rule, the delay model, the late-tick
model, the stability check with an input delay, the observer over a sample gap, the horizon
plan, and the offline prediction with the delay model. No rclpy."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.controller import (
    ControllerConfig,
    ObserverConfig,
    PCSMCController,
    check_stability,
    max_stable_gain,
    zoh_coefficients,
)
from dualstage_ros.core.errors import ConfigurationError, InputError
from dualstage_ros.core.model import DualStageModel, StageModel
from dualstage_ros.core.safety import CommandCheck, check_command
from dualstage_ros.core.simulate import SimConfig, simulate
from dualstage_ros.core.timing import DelayConfig, InputSchedule, LateTicks
from dualstage_ros.core.trajectory import RefSample
from dualstage_ros.drivers.sim import SimulatedStage

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = DualStageModel()
REST = RefSample(0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- horizon rule
def test_schedule_applies_the_pair_of_each_period_and_holds_the_last() -> None:
    s = InputSchedule(0)
    assert s.input_for(0) == (0.0, 0.0)  # nothing received: zero
    s.push(5, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert s.input_for(4) == (0.0, 0.0)  # before the answered sample: not in effect
    assert s.input_for(5) == (0.1, 0.2)
    assert s.input_for(6) == (0.3, 0.4)  # a late tick / late answer: the planned pair
    assert s.input_for(7) == (0.5, 0.6)
    assert s.input_for(9) == (0.5, 0.6)  # past the horizon: the last pair held
    s.push(6, [0.7, 0.8])  # newer command replaces it from its own period on
    assert s.input_for(5) == (0.1, 0.2)
    assert s.input_for(6) == (0.7, 0.8)
    assert not s.push(4, [0.0, 0.0])  # older than the newest: ignored
    assert s.input_for(6) == (0.7, 0.8)


def test_schedule_says_how_far_a_period_lies_past_the_horizon() -> None:
    s = InputSchedule(0)
    assert s.past_horizon(3) is None  # nothing received
    s.push(5, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])  # H = 3: periods 5, 6, 7 planned
    assert s.past_horizon(4) is None  # not in effect yet
    assert [s.past_horizon(m) for m in (5, 7, 8, 12)] == [-2, 0, 1, 5]
    d = InputSchedule(1)
    d.push(0, [0.1, 0.0, 0.2, 0.0])  # D = 1, H = 2: periods 1, 2 planned
    assert [d.past_horizon(m) for m in (0, 1, 2, 3)] == [None, -1, 0, 1]


def test_schedule_delay_shifts_every_command_by_d_periods() -> None:
    s = InputSchedule(1)
    s.push(0, [0.1, 0.0, 0.2, 0.0])
    assert s.input_for(0) == (0.0, 0.0)  # D = 1: command 0 drives period 1
    s.push(1, [0.3, 0.0, 0.4, 0.0])
    assert s.input_for(1) == (0.1, 0.0)
    assert s.input_for(2) == (0.3, 0.0)
    assert s.input_for(3) == (0.4, 0.0)
    with pytest.raises(InputError):
        s.push(2, [0.1, 0.2, 0.3])
    with pytest.raises(InputError):
        InputSchedule(-1)


def test_late_ticks_are_seeded_and_have_the_stated_rate() -> None:
    cfg = DelayConfig(late_tick_probability=0.1, late_tick_periods=4, seed=3)
    a = [LateTicks(cfg).next() for _ in range(1)]
    seq1 = LateTicks(cfg)
    seq2 = LateTicks(cfg)
    x = [seq1.next() for _ in range(5000)]
    assert x == [seq2.next() for _ in range(5000)]
    assert set(x) == {1, 4} and a[0] in (1, 4)
    frac = x.count(4) / len(x)
    assert abs(frac - 0.1) < 4.0 * math.sqrt(0.1 * 0.9 / len(x))  # 4 sigma
    assert all(LateTicks(DelayConfig()).next() == 1 for _ in range(100))
    with pytest.raises(ConfigurationError):
        DelayConfig(late_tick_probability=1.5)


def test_check_command_accepts_a_horizon_of_pairs() -> None:
    assert check_command([0.1, 0.2, 0.3, 0.4], pairs=2) is CommandCheck.OK
    assert check_command([0.1, 0.2, 0.3, 0.4]) is CommandCheck.WRONG_LENGTH  # says 1 pair
    assert check_command([0.1, 0.2, 0.3], pairs=2) is CommandCheck.WRONG_LENGTH
    assert check_command([0.1, 0.2, math.nan, 0.4], pairs=2) is CommandCheck.NOT_FINITE
    assert check_command([0.1, 0.2, 0.3, 1.5], pairs=2) is CommandCheck.OUT_OF_RANGE


def test_simulated_driver_plays_the_horizon_on_its_clock() -> None:
    """A late tick of the host (three periods integrated on one command): the driver applies
    the pair of each period, then holds the last."""
    from dualstage_ros.core.plant import PlantConfig
    from dualstage_ros.core.spec import to_flat

    pns = 1_000_000
    drv = SimulatedStage()
    drv.configure(to_flat(PlantConfig()), pns)
    drv.advance(pns)  # period 0 at zero input
    drv.write_horizon([0.1, -0.1, 0.2, -0.2, 0.3, -0.3], start_ns=1 * pns, period_ns=pns)
    applied = []
    for _ in range(4):  # periods 1..4 in one late tick
        drv.advance(pns)
        applied.append(drv.read().applied)
    assert applied == [(0.1, -0.1), (0.2, -0.2), (0.3, -0.3), (0.3, -0.3)]
    drv.write(0.5, 0.0)  # a plain write holds from now on
    drv.advance(pns)
    assert drv.read().applied == (0.5, 0.0)


# ----------------------------------------------------------------------------- stability + delay
def _direct_radius(lam: float, dt: float, delay: int) -> float:
    """Spectral radius of one double integrator (a = 0) under ``u_k = -(Kp e + Kd v)`` applied
    ``delay`` whole periods late, built directly from the ZOH equations (not the probe)."""
    kp, kd = lam * lam, 2.0 * lam
    n = 2 + delay
    a = np.zeros((n, n))
    # state: e, v, u_{k-1} .. u_{k-delay}; input applied over period k: u_{k-delay}
    if delay == 0:
        a[0, :2] = [1.0 - kp * dt * dt / 2, dt - kd * dt * dt / 2]
        a[1, :2] = [-kp * dt, 1.0 - kd * dt]
        return float(np.max(np.abs(np.linalg.eigvals(a))))
    a[0, 0], a[0, 1], a[0, 1 + delay] = 1.0, dt, dt * dt / 2
    a[1, 1], a[1, 1 + delay] = 1.0, dt
    a[2, 0], a[2, 1] = -kp, -kd  # the new output
    for j in range(3, n):
        a[j, j - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def test_stability_with_delay_matches_a_direct_eigenvalue_computation() -> None:
    """Coarse-only loop of a near-ideal stage, observer and null motion off: the probed closed
    loop is the PD of eq 26 on the double integrator, so its radius with a delay of 0, 1, 2
    periods equals the direct computation (the fine stage's PD is the same law)."""
    model = DualStageModel(StageModel(1e-9, 10.0), StageModel(1e-9, 40.0))
    dt = 1e-3
    for lam in (100.0, 300.0):
        cfg = ControllerConfig(
            lambda_coarse=lam,
            p_coarse=lam,
            lambda_end=lam,
            p_end=lam,
            mode="coarse_only",
            velocity_source="measured",
            stability_gain_tolerance=0.0,
            on_unstable="ignore",
            observer=ObserverConfig(enabled=False),
        )
        for delay in (0, 1, 2):
            rep = check_stability(model, cfg, dt, delay_periods=float(delay))
            cases = [v for k, v in rep.cases.items() if k.endswith(f"delay {delay:g} periods")]
            rho = cases[0] if delay else rep.spectral_radius
            assert_allclose(rho, _direct_radius(lam, dt, delay), rtol=1e-6)


def test_stability_bound_with_delay_predicts_the_simulated_divergence() -> None:
    """The bound of the nominal plant with one period of delay (the 1 kHz gains of the shipped
    file are inside the lockstep bound, outside this one): the simulated loop with
    delay.periods = 1 settles 10 % below the bound and oscillates on the fine stop 20 % above."""
    base = load_sim_config(ROOT / "config" / "realtime_1khz.yaml")
    ctrl = dataclasses.replace(base.controller, velocity_source="measured", on_unstable="ignore")
    lam_max = max_stable_gain(base.nominal, ctrl, base.dt, plant=base.nominal, delay_periods=1.0)
    assert 100.0 < lam_max < 500.0  # measured: 428 rad/s
    assert check_stability(base.nominal, ctrl, base.dt, delay_periods=0.0).stable
    assert not check_stability(base.nominal, ctrl, base.dt, delay_periods=1.0).stable

    def run(lam: float) -> tuple[float, float]:
        c = dataclasses.replace(ctrl, lambda_end=lam, p_end=lam)
        cfg = dataclasses.replace(base, controller=c, delay=DelayConfig(periods=1), duration_s=0.3)
        r = simulate(cfg)
        late = r.t > 0.2  # 150 ms after the move
        return float(np.abs(r.y2).max()), float(np.abs(r.y1 + r.y2 - r.yr)[late].max())

    stroke = base.plant.fine_stroke_m
    fine_hi, e_hi = run(1.2 * lam_max)
    fine_lo, e_lo = run(0.9 * lam_max)
    assert fine_hi >= 0.999 * stroke and e_hi > 20e-6  # measured: on the stop, 56 um
    assert fine_lo < 0.8 * stroke and e_lo < 10e-6  # measured: 5 um


def test_stability_delay_is_validated_and_reported() -> None:
    cfg = ControllerConfig(on_unstable="ignore")
    with pytest.raises(ConfigurationError, match="delay_periods"):
        check_stability(NOMINAL, cfg, 1e-3, delay_periods=-1.0)
    rep = check_stability(NOMINAL, cfg, 2e-4, delay_periods=0.5)
    assert "delay up to 0.5 periods" in rep.message
    assert any("delay 0.25 periods" in k for k in rep.cases)  # 0, D/2, D checked
    assert rep.spectral_radius >= check_stability(NOMINAL, cfg, 2e-4).spectral_radius


# ----------------------------------------------------------------------------- observer over a gap
def _plant_run(
    ctrl: PCSMCController,
    psi: tuple[float, float],
    inputs: list[tuple[float, float]],
    y1: float,
    v1: float,
    y2: float,
    v2: float,
    dt: float,
) -> tuple[float, ...]:
    c = [zoh_coefficients(NOMINAL.coarse.a, dt), zoh_coefficients(NOMINAL.fine.a, dt)]
    b = [NOMINAL.coarse.b, NOMINAL.fine.b]
    st = [[y1, v1], [y2, v2]]
    for u in inputs:
        for j in (0, 1):
            phi, g, h = c[j]
            w = u[j] + psi[j]
            y, v = st[j]
            st[j] = [y + g * v + h * b[j] * w, phi * v + g * b[j] * w]
    return st[0][0], st[0][1], st[1][0], st[1][1]


@pytest.mark.parametrize("measured", [True, False])
def test_observer_over_a_gap_estimates_the_true_perturbation(measured: bool) -> None:
    """A sample 3 periods after the last (a late tick, the plan's pairs applied): the raw
    estimate is the true constant perturbation, not a kick (without the gap correction the
    same sample reads as a perturbation of order one)."""
    dt = 1e-3
    cfg = ControllerConfig(
        observer=ObserverConfig(q_order=0),
        velocity_source="measured" if measured else "estimated",
        on_unstable="ignore",
    )
    psi = (0.03, -0.05)
    ctrl = PCSMCController(NOMINAL, cfg, dt)
    ctrl.reset(0.0, 0.0)
    y1 = v1 = y2 = v2 = 0.0
    ref = RefSample(1e-5, 0.0, 0.0)
    for _ in range(6):  # on time, to a steady estimate
        out = ctrl.step(y1, y2, v1 if measured else None, v2 if measured else None, ref)
        y1, v1, y2, v2 = _plant_run(ctrl, psi, [out.u], y1, v1, y2, v2, dt)
    out = ctrl.step(y1, y2, v1 if measured else None, v2 if measured else None, ref)
    plan = ctrl.plan([ref, ref])
    pairs = [(plan[0], plan[1]), (plan[2], plan[3]), (plan[4], plan[5])]
    y1, v1, y2, v2 = _plant_run(ctrl, psi, pairs, y1, v1, y2, v2, dt)
    blind = copy.deepcopy(ctrl)  # the same sample read as one period after the last
    bo = blind.step(y1, y2, v1 if measured else None, v2 if measured else None, ref)
    out = ctrl.step(y1, y2, v1 if measured else None, v2 if measured else None, ref, periods=3)
    labels = PCSMCController.INTERNAL_LABELS
    raw = out.internals[labels.index("psi_raw1")], out.internals[labels.index("psi_raw2")]
    assert_allclose(raw, psi, atol=1e-6)
    labels_i = labels.index("psi_raw1")
    # without the interval the same sample reads as a perturbation change (measured: 0.026
    # with measured velocity, against < 1e-6 with it)
    assert abs(bo.internals[labels_i] - psi[0]) > 0.01
    if not measured:
        assert_allclose(out.internals[labels.index("v1_hat")], v1, atol=1e-8)
    # the next on-time sample (second difference across the gap) is exact too
    y1, v1, y2, v2 = _plant_run(ctrl, psi, [out.u], y1, v1, y2, v2, dt)
    nxt = ctrl.step(y1, y2, v1 if measured else None, v2 if measured else None, ref)
    raw = nxt.internals[labels.index("psi_raw1")], nxt.internals[labels.index("psi_raw2")]
    assert_allclose(raw, psi, atol=1e-6)
    with pytest.raises(InputError):
        ctrl.step(0.0, 0.0, None, None, ref, periods=0)


def test_plan_first_pair_is_the_command_and_follows_the_reference_switch() -> None:
    dt = 1e-3
    ctrl = PCSMCController(NOMINAL, ControllerConfig(), dt)
    ctrl.reset(0.0, 0.0)
    acc = 0.9 * NOMINAL.coarse.b
    out = ctrl.step(0.0, 0.0, 0.0, 0.0, RefSample(0.0, 0.0, acc))
    up = RefSample(0.5 * acc * dt * dt, acc * dt, acc)
    down = RefSample(2 * acc * dt * dt, 2 * acc * dt, -acc)  # the bang-bang switch
    plan = ctrl.plan([up, down])
    assert plan[:2] == list(out.u)
    assert len(plan) == 6
    # on its own prediction (nominal, no error) the next input stays near the feedforward and
    # the switch reverses the coarse input
    assert plan[2] > 0.5
    assert plan[4] < -0.5


# ----------------------------------------------------------------------------- prediction
def test_simulate_without_delay_model_is_todays_loop() -> None:
    """delay = none and horizon 1 or 5: bit-identical to the plain loop (lockstep twin)."""
    cfg = load_sim_config(ROOT / "config" / "realtime_1khz.yaml")
    plain = simulate(
        dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, horizon_periods=1))
    )
    horizon = simulate(cfg)
    assert np.array_equal(plain.y1, horizon.y1) and np.array_equal(plain.y2, horizon.y2)


def test_simulate_delay_model_is_deterministic_and_the_horizon_helps() -> None:
    """Late ticks of 5 periods (seeded): the same seed gives the same run; with the 5-period
    horizon the worst error over 4 seeds stays far below the held command's (which reaches the
    fine stop)."""
    base = load_sim_config(ROOT / "config" / "realtime_1khz.yaml")
    late = DelayConfig(late_tick_probability=0.05, late_tick_periods=5, seed=1)
    cfg = dataclasses.replace(base, delay=late)
    a, b = simulate(cfg), simulate(cfg)
    assert np.array_equal(a.y1, b.y1) and np.array_equal(a.u, b.u)
    lockstep = simulate(base)
    assert len(a.t) == len(lockstep.t)
    e_lock = float(np.abs(lockstep.y1 + lockstep.y2 - lockstep.yr).max())

    def worst(horizon: int) -> tuple[float, float]:
        ctrl = dataclasses.replace(cfg.controller, horizon_periods=horizon)
        runs = [
            simulate(
                dataclasses.replace(cfg, controller=ctrl, delay=dataclasses.replace(late, seed=s))
            )
            for s in range(4)
        ]
        return (
            max(float(np.abs(r.y1 + r.y2 - r.yr).max()) for r in runs),
            max(float(np.abs(r.y2).max()) for r in runs),
        )

    e_h, _ = worst(5)
    e_held, fine_held = worst(1)
    assert e_lock < 7e-6
    assert e_h < 10.0 * e_lock  # measured: 35 um worst over seeds 0..7 (lockstep 5.8 um)
    assert e_held > 3.0 * e_h  # measured: 250 um
    assert fine_held >= 0.999 * base.plant.fine_stroke_m


def test_delay_keys_in_the_yaml_round_trip(tmp_path: Path) -> None:
    from dualstage_ros.config import dump_yaml

    cfg = dataclasses.replace(SimConfig(), delay=DelayConfig(periods=1, seed=7))
    p = tmp_path / "x.yaml"
    p.write_text(dump_yaml(cfg))
    assert load_sim_config(p).delay == cfg.delay
    assert "delay:" in p.read_text()


def test_shipped_realtime_configs_are_stable_with_their_delay() -> None:
    for name in ("realtime_1khz.yaml", "realtime_500hz.yaml"):
        cfg = load_sim_config(ROOT / "config" / name)
        assert cfg.controller.stability_delay_periods > 0.0
        rep = check_stability(cfg.nominal, cfg.controller, cfg.dt)
        assert rep.stable and rep.spectral_radius < 0.95, (name, rep.message)
        lam = max_stable_gain(cfg.nominal, cfg.controller, cfg.dt)
        assert lam > 1.15 * cfg.controller.lambda_end  # the stated margin in gain
        assert not cfg.delay.active  # the timer loop's own timing, no extra model
