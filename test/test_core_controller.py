"""PCSMC controller (core/controller.py) in closed loop with the real plant (core/plant.py).

The tests check the theory of the paper (eqs 20-29, ERRATA fixed) on the exact ZOH plant: null
motion is dynamically consistent, the error dynamics are eq 28, the bandwidths are lambda, the
observer removes constant disturbances without winding up, restarts are bumpless, the batch
controller equals the scalar one, and the stability check predicts what the simulation does.
"""

from __future__ import annotations

import dataclasses
import math
import random
import warnings
from typing import NamedTuple

import numpy as np
import pytest

from dualstage_ros.core.controller import (
    INTERNAL_LABELS,
    BatchPCSMCController,
    ControllerConfig,
    ControlStatus,
    NullMotionConfig,
    ObserverConfig,
    PCSMCController,
    check_stability,
    max_stable_gain,
    zoh_coefficients,
)
from dualstage_ros.core.errors import ConfigurationError, InputError, StabilityError
from dualstage_ros.core.model import DualStageModel, StageModel
from dualstage_ros.core.perturbation import (
    PerturbationConfig,
    SineDisturbanceConfig,
    StagePerturbationConfig,
    StepDisturbanceConfig,
)
from dualstage_ros.core.plant import DualStagePlant, EncoderConfig, PlantConfig
from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

NOMINAL = DualStageModel()
B1, B2 = NOMINAL.coarse.b, NOMINAL.fine.b
IDX = {name: i for i, name in enumerate(INTERNAL_LABELS)}


class Ref(NamedTuple):
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


REST = Ref()


def ctrl_cfg(
    observer: bool = True,
    null_motion: bool = True,
    mode: str = "dual",
    velocity_source: str = "auto",
    **gains: float,
) -> ControllerConfig:
    return ControllerConfig(
        mode=mode,
        velocity_source=velocity_source,
        observer=ObserverConfig(enabled=observer),
        null_motion=NullMotionConfig(enabled=null_motion),
        **gains,
    )


def plant_cfg(
    coarse: StagePerturbationConfig | None = None,
    fine: StagePerturbationConfig | None = None,
    velocity: bool = True,
    stroke: float = 5e-4,
    true: DualStageModel = NOMINAL,
) -> PlantConfig:
    """True plant: nominal parameters, no perturbation unless given, ideal encoders."""
    pert = PerturbationConfig(
        enabled=coarse is not None or fine is not None,
        coarse=coarse or StagePerturbationConfig(),
        fine=fine or StagePerturbationConfig(),
    )
    return PlantConfig(
        coarse=true.coarse,
        fine=true.fine,
        fine_stroke_m=stroke,
        perturbation=pert,
        encoder=EncoderConfig(velocity=velocity),
    )


def step_dist(amplitude: float) -> StagePerturbationConfig:
    return StagePerturbationConfig(step=StepDisturbanceConfig(amplitude=amplitude, time_s=0.0))


def sine_dist(amplitude: float, freq_hz: float) -> StagePerturbationConfig:
    return StagePerturbationConfig(
        sine=SineDisturbanceConfig(amplitude=amplitude, frequency_hz=freq_hz)
    )


class Run(NamedTuple):
    t: np.ndarray
    y1: np.ndarray
    y2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    u: np.ndarray
    psi: np.ndarray  # true perturbation applied over the period after t_k
    internals: np.ndarray
    saturated: np.ndarray


def closed_loop(
    ctrl: PCSMCController,
    plant: DualStagePlant,
    n: int,
    ref: Ref | None = None,
) -> Run:
    """n control periods of the loop measure -> step -> plant.step (reference constant)."""
    ref = ref or REST
    rows: list[tuple[float, ...]] = []
    ints: list[tuple[float, ...]] = []
    sats: list[bool] = []
    for _ in range(n):
        m = plant.measure()
        y1, v1, y2, v2 = plant.state
        out = ctrl.step(m.y1, m.y2, m.v1, m.v2, ref)
        plant.step(*out.u)
        rows.append((m.t, y1, y2, v1, v2, *out.u, *plant.perturbation))
        ints.append(out.internals)
        sats.append(out.status is ControlStatus.SATURATED)
    a = np.array(rows)
    return Run(
        a[:, 0],
        a[:, 1],
        a[:, 2],
        a[:, 3],
        a[:, 4],
        a[:, 5:7],
        a[:, 7:9],
        np.array(ints),
        np.array(sats),
    )


def make(
    cfg: ControllerConfig, pcfg: PlantConfig, rate: float, y1: float = 0.0, y2: float = 0.0
) -> tuple[PCSMCController, DualStagePlant]:
    dt = 1.0 / rate
    return PCSMCController(NOMINAL, cfg, dt), DualStagePlant(pcfg, dt, y1=y1, y2=y2)


# ----------------------------------------------------------------------------- discretization


def test_zoh_coefficients_match_matrix_exponential_series() -> None:
    """phi, g, h equal the exact ZOH integrals of y'' + a y' = b w (checked by fine Euler)."""
    for a, dt in ((2.146, 1e-3), (2.695, 1e-4), (50.0, 2e-3), (1e-3, 1e-3)):
        phi, g, h = zoh_coefficients(a, dt)
        # integrate v' = -a v + 1, y' = v from rest with many RK4 steps
        n = 2000
        s = dt / n
        y = v = 0.0
        for _ in range(n):
            k1v, k1y = -a * v + 1, v
            k2v, k2y = -a * (v + s / 2 * k1v) + 1, v + s / 2 * k1v
            k3v, k3y = -a * (v + s / 2 * k2v) + 1, v + s / 2 * k2v
            k4v, k4y = -a * (v + s * k3v) + 1, v + s * k3v
            v += s / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            y += s / 6 * (k1y + 2 * k2y + 2 * k3y + k4y)
        assert phi == pytest.approx(math.exp(-a * dt), rel=1e-15)
        assert g == pytest.approx(v, rel=1e-10)
        assert h == pytest.approx(y, rel=1e-9)


# ----------------------------------------------------------------------------- null motion


def test_null_motion_has_zero_nominal_end_point_acceleration() -> None:
    """b1 u_n1 + b2 u_n2 = 0 to machine precision for any state and any nominal model."""
    rng = random.Random(7)
    for _ in range(50):
        b1, b2 = rng.uniform(1, 100), rng.uniform(1, 100)
        nom = DualStageModel(StageModel(2.0, b1), StageModel(3.0, b2))
        cfg = dataclasses.replace(ctrl_cfg(), on_unstable="ignore")
        ctrl = PCSMCController(nom, cfg, 1e-3)
        out = ctrl.step(rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-4, 1e-4), 1e-3, -2e-3, REST)
        un1, un2 = out.internals[IDX["u_n1"]], out.internals[IDX["u_n2"]]
        assert un2 != 0.0
        assert abs(b1 * un1 + b2 * un2) <= 4 * np.finfo(float).eps * (abs(b1 * un1) + 1e-300)
        # direction: u_n = [-b2, b1] / (b1 + b2) * gamma
        assert un1 / un2 == pytest.approx(-b2 / b1, rel=1e-12)


def _ode2(p1: float, p0: float, x0: float, t: np.ndarray) -> np.ndarray:
    """x'' + p1 x' + p0 x = 0 from (x0, 0), RK4 with 20 sub-steps per sample of t."""
    out = np.empty_like(t)
    x, v, tc = x0, 0.0, 0.0
    for i, tk in enumerate(t):
        n = 20
        h = (tk - tc) / n
        for _ in range(n):

            def f(x: float, v: float) -> tuple[float, float]:
                return v, -p1 * v - p0 * x

            k1 = f(x, v)
            k2 = f(x + h / 2 * k1[0], v + h / 2 * k1[1])
            k3 = f(x + h / 2 * k2[0], v + h / 2 * k2[1])
            k4 = f(x + h * k3[0], v + h * k3[1])
            x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        tc = tk
        out[i] = x
    return out


def test_null_motion_pulls_fine_stage_to_neutral_without_moving_end_point() -> None:
    """Start with the fine stage 100 um off neutral and the end point on target.

    With null motion the fine offset follows the predicted restoring dynamics
    ``e1'' + (2 lambda_1 + c kd) e1' + (lambda_1^2 + c kp) e1 = 0`` (c = b1 b2/(b1 + b2);
    y2 = -e1 as the end point is held) within 3 % of the offset, clearly faster than without it
    (double root at -lambda_1), and the end point stays put (error < 0.1 % of the offset).
    """
    rate, n = 5000.0, 600
    res = {}
    for nm in (True, False):
        ctrl, plant = make(ctrl_cfg(null_motion=nm), plant_cfg(), rate, y1=-1e-4, y2=1e-4)
        run = closed_loop(ctrl, plant, n)
        res[nm] = run
        e = run.y1 + run.y2
        assert np.max(np.abs(e)) < 1e-7, nm
    t = res[True].t
    k = int(0.02 * rate)  # 20 ms
    y2_nm, y2_no = abs(res[True].y2[k]), abs(res[False].y2[k])
    assert y2_nm < 0.35 * y2_no
    nmc = NullMotionConfig()
    c = B1 * B2 / (B1 + B2)
    pred = _ode2(2 * 100.0 + c * nmc.kd, 100.0**2 + c * nmc.kp, 1e-4, t)
    assert np.max(np.abs(res[True].y2 - pred)) < 0.03 * 1e-4
    pred_no = _ode2(2 * 100.0, 100.0**2, 1e-4, t)
    assert np.max(np.abs(res[False].y2 - pred_no)) < 0.03 * 1e-4


# ----------------------------------------------------------------------------- eq 28


def _fit_double_pole(t: np.ndarray, e: np.ndarray) -> float:
    """Least-squares lambda of e(t) = e0 (1 + lambda t) exp(-lambda t) (golden section)."""

    def sse(lam: float) -> float:
        model = e[0] * (1 + lam * t) * np.exp(-lam * t)
        return float(np.sum((e - model) ** 2))

    lo, hi = 1.0, 1.0e4
    gr = (math.sqrt(5) - 1) / 2
    for _ in range(80):
        a = hi - gr * (hi - lo)
        b = lo + gr * (hi - lo)
        if sse(a) < sse(b):
            hi = b
        else:
            lo = a
    return (lo + hi) / 2


@pytest.mark.parametrize("velocity", [True, False], ids=["measured-v", "position-only"])
def test_initial_error_decays_as_eq28_double_pole(velocity: bool) -> None:
    """e(0) = 1 um at rest, no perturbation, no saturation: e(t) = e0 (1 + lam t) e^{-lam t}.

    End point: fine offset with the coarse on target (lambda = 500); coarse: coarse offset with
    the end point on target and null motion off (lambda_1 = 100). The fitted pole is within 10 %
    of lambda at 5 kHz (lambda dt = 0.1); the fit residual is small, i.e. the shape is eq 28.
    """
    rate = 5000.0
    # end point
    cfg = ctrl_cfg(null_motion=False)
    ctrl, plant = make(cfg, plant_cfg(velocity=velocity), rate, y1=0.0, y2=1e-6)
    run = closed_loop(ctrl, plant, int(0.02 * rate))
    assert not run.saturated.any()
    e = run.y1 + run.y2
    lam = _fit_double_pole(run.t, e)
    assert lam == pytest.approx(500.0, rel=0.10)
    model = e[0] * (1 + lam * run.t) * np.exp(-lam * run.t)
    assert np.max(np.abs(e - model)) < 0.03 * 1e-6
    assert np.max(np.abs(run.y1)) < 1e-18  # the coarse loop never saw the fine offset
    # coarse
    ctrl, plant = make(cfg, plant_cfg(velocity=velocity), rate, y1=1e-6, y2=-1e-6)
    run = closed_loop(ctrl, plant, int(0.08 * rate))
    lam1 = _fit_double_pole(run.t, run.y1)
    assert lam1 == pytest.approx(100.0, rel=0.10)
    assert np.max(np.abs(run.y1 + run.y2)) < 1e-9  # end point held while the coarse moves


def _sampled_poles(e: np.ndarray) -> np.ndarray:
    """Roots of the 2nd-order recurrence e_{k+2} = c1 e_{k+1} + c0 e_k fitted to the samples."""
    a = np.column_stack([e[1:-1], e[:-2]])
    (c1, c0), *_ = np.linalg.lstsq(a, e[2:], rcond=None)
    return np.sort(np.roots([1.0, -c1, -c0]).real)


@pytest.mark.parametrize("design", ["continuous", "discrete"])
def test_discrete_gain_design_keeps_eq28_at_low_rate(design: str) -> None:
    """At 1 kHz (lambda dt = 0.5) the printed gains split the double pole of eq 28: the
    identified sampled poles are 0.180 and 0.695 (decay 1716 and 364 rad/s) instead of
    2 x exp(-0.5) = 0.607. The discrete design places both at exp(-lambda dt): the sampled
    decay is eq 28's again (fitted lambda within 10 %, poles within 1 %)."""
    rate = 1000.0
    cfg = dataclasses.replace(ctrl_cfg(null_motion=False), gain_design=design)
    ctrl, plant = make(cfg, plant_cfg(), rate, y1=0.0, y2=1e-6)
    run = closed_loop(ctrl, plant, 30)
    e = run.y1 + run.y2
    lam = _fit_double_pole(run.t, e)
    poles = _sampled_poles(e[:12])
    if design == "discrete":
        assert lam == pytest.approx(500.0, rel=0.10)
        np.testing.assert_allclose(poles, [math.exp(-0.5)] * 2, rtol=0.01)
    else:
        assert abs(lam / 500.0 - 1.0) > 0.10
        np.testing.assert_allclose(poles, [0.1798, 0.6952], rtol=0.01)


# ----------------------------------------------------------------------------- bandwidth


def _error_amplitude(run: Run, err: np.ndarray, omega: float, t_from: float) -> float:
    """Amplitude of the omega component of err(t) for t >= t_from (least-squares sine fit)."""
    w = run.t >= t_from
    t = run.t[w]
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, err[w], rcond=None)
    return float(math.hypot(coef[0], coef[1]))


def _bandwidth(stage: str, lam: float, rate: float) -> float:
    """-6 dB frequency [rad/s] of the measured input-disturbance -> error response.

    Measurement: observer off (so the feedback alone acts, eq 28 with Psi_tilde = Psi), a
    sinusoidal input disturbance of amplitude 0.01 on the stage, the steady-state error amplitude
    from a sine fit, normalized by the measured DC response to a 0.01 step disturbance. For
    eq 28 with P = lambda the response is b/(s + lambda)^2, whose magnitude relative to DC is
    lambda^2 / (lambda^2 + w^2): exactly 1/2 (-6 dB) at w = lambda, so this bandwidth is the
    closed-loop pole frequency. The crossing is found by bisection on log(w).
    """
    cfg = ctrl_cfg(observer=False, null_motion=False)
    dt = 1.0 / rate

    def error(run: Run) -> np.ndarray:
        return run.y1 if stage == "coarse" else run.y1 + run.y2

    def pert(d: StagePerturbationConfig) -> PlantConfig:
        return plant_cfg(coarse=d) if stage == "coarse" else plant_cfg(fine=d)

    settle = 12.0 / lam
    ctrl, plant = make(cfg, pert(step_dist(0.01)), rate)
    run = closed_loop(ctrl, plant, int(settle / dt))
    dc = abs(float(error(run)[-1]))

    def gain(omega: float) -> float:
        f = omega / (2 * math.pi)
        ctrl, plant = make(cfg, pert(sine_dist(0.01, f)), rate)
        t_end = settle + 4 * 2 * math.pi / omega
        run = closed_loop(ctrl, plant, int(t_end / dt))
        return _error_amplitude(run, error(run), omega, settle) / dc

    lo, hi = 0.3 * lam, 3.0 * lam
    assert gain(lo) > 0.5 > gain(hi)
    for _ in range(10):
        mid = math.sqrt(lo * hi)
        if gain(mid) > 0.5:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


@pytest.mark.parametrize(("stage", "lam"), [("coarse", 100.0), ("end", 500.0)])
def test_measured_closed_loop_bandwidth_is_lambda(stage: str, lam: float) -> None:
    """The measured -6 dB disturbance-rejection bandwidth is lambda within 20 % at 2 kHz."""
    bw = _bandwidth(stage, lam, 2000.0)
    assert bw == pytest.approx(lam, rel=0.20)


# ----------------------------------------------------------------------------- observer


@pytest.mark.parametrize("velocity", [True, False], ids=["measured-v", "position-only"])
def test_observer_removes_constant_disturbance_error(velocity: bool) -> None:
    """Constant input disturbances (0.05 coarse, -0.05 fine): without the observer a
    steady-state error b psi / lambda^2 remains; with it the error vanishes."""
    rate, n = 2000.0, 600
    pc = plant_cfg(coarse=step_dist(0.05), fine=step_dist(-0.05), velocity=velocity)
    res = {}
    for obs in (False, True):
        ctrl, plant = make(ctrl_cfg(observer=obs, null_motion=False), pc, rate)
        res[obs] = closed_loop(ctrl, plant, n)
    e_off = res[False].y1[-1] + res[False].y2[-1]
    e1_off = res[False].y1[-1]
    # the steady state predicted by eq 28 (the discrete loop has the same DC gain)
    assert e1_off == pytest.approx(B1 * 0.05 / 100.0**2, rel=0.02)
    assert e_off == pytest.approx((B1 * 0.05 - B2 * 0.05) / 500.0**2, rel=0.02)
    on = res[True]
    assert abs(on.y1[-1] + on.y2[-1]) < 1e-6 * abs(e_off)
    assert abs(on.y1[-1]) < 1e-6 * abs(e1_off)
    psi_hat = on.internals[-1, [IDX["psi_hat1"], IDX["psi_hat2"]]]
    np.testing.assert_allclose(psi_hat, [0.05, -0.05], rtol=1e-6)


def test_observer_does_not_wind_up_under_saturation() -> None:
    """A 5 mm step of the reference saturates the inputs for tens of periods while a -0.2 input
    disturbance opposes the coarse stage: the estimate stays on the true perturbation (it is
    built from the applied, saturated input; fed the unsaturated demand it would absorb the
    demand excess, > 1 here) and the loop settles on target with the disturbance cancelled."""
    rate = 2000.0
    pc = plant_cfg(coarse=step_dist(-0.2), stroke=2e-2)
    ctrl, plant = make(ctrl_cfg(), pc, rate)
    run = closed_loop(ctrl, plant, int(0.4 * rate), Ref(position=5e-3))
    sat = run.saturated
    assert sat[:20].all()
    unsat = run.internals[:, IDX["u_unsat1"]]
    assert np.max(np.abs(unsat[sat])) > 2.0  # demand far beyond the limit
    psi_hat1 = run.internals[:, IDX["psi_hat1"]]
    k = np.nonzero(sat)[0]
    k = k[k > 40]  # after the first-order Q filter has converged (tau = 1.6 ms = 3.2 periods)
    assert len(k) > 10
    assert np.max(np.abs(psi_hat1[k] + 0.2)) < 0.01
    e = run.y1 + run.y2 - 5e-3
    assert np.max(np.abs(e[-100:])) < 1e-9


# ----------------------------------------------------------------------------- estimation


def test_position_only_velocity_estimate_is_exact_for_nominal_plant() -> None:
    """With position-only measurement the velocity estimate equals the true velocity (exact ZOH
    model), also under a constant disturbance two periods after it starts."""
    rate = 1000.0
    pc = plant_cfg(coarse=step_dist(0.1), fine=step_dist(-0.1), velocity=False)
    ctrl, plant = make(ctrl_cfg(), pc, rate, y1=0.0, y2=0.0)
    run = closed_loop(ctrl, plant, 100, Ref(position=1e-4))
    v_hat = run.internals[:, [IDX["v1_hat"], IDX["v2_hat"]]]
    v_true = np.column_stack([run.v1, run.v2])
    np.testing.assert_allclose(v_hat[2:], v_true[2:], rtol=0, atol=1e-12)
    assert np.max(np.abs(v_true)) > 1e-3  # the stages did move
    psi_raw = run.internals[2:, [IDX["psi_raw1"], IDX["psi_raw2"]]]
    np.testing.assert_allclose(psi_raw, [[0.1, -0.1]] * len(psi_raw), atol=1e-9)


def test_velocity_source_measured_requires_velocities() -> None:
    ctrl = PCSMCController(NOMINAL, ctrl_cfg(velocity_source="measured"), 1e-3)
    with pytest.raises(InputError, match="v1"):
        ctrl.step(0.0, 0.0, None, None, REST)
    est = PCSMCController(NOMINAL, ctrl_cfg(velocity_source="estimated"), 1e-3)
    # estimated ignores a (wrong) measured velocity
    out = est.step(0.0, 0.0, 5.0, 5.0, REST)
    assert out.internals[IDX["v1_hat"]] == 0.0


def _move(rate: float, ref_next: bool) -> tuple[float, float]:
    """Paper's 5 mm time-optimal move (alpha 0.9), ideal plant: max |e| [m], saturated share."""
    dt = 1.0 / rate
    gen = ReferenceGenerator(NOMINAL.coarse, TrajectoryConfig())
    ctrl, plant = make(ctrl_cfg(), plant_cfg(), rate)
    err, sat = [], 0
    n = int((gen.end_time + 0.05) * rate)
    for k in range(n):
        r = gen.sample(k * dt)
        m = plant.measure()
        nxt = gen.sample((k + 1) * dt) if ref_next else None
        out = ctrl.step(m.y1, m.y2, m.v1, m.v2, r, ref_next=nxt)
        plant.step(*out.u)
        err.append(abs(m.y1 + m.y2 - r.position))
        sat += out.status is ControlStatus.SATURATED
    return max(err), sat / n


def test_period_average_feedforward_removes_switch_error() -> None:
    """The acceleration of the bang-bang reference switches inside a control period; the
    sampled a_r(t_k) then feeds forward the wrong acceleration for one period, which the stiff
    end-point loop corrects with saturated inputs. The period average (ref_next) removes it: at
    1 kHz the max error of the ideal 5 mm move drops by > 10x and nothing saturates."""
    e_sampled, sat_sampled = _move(1000.0, ref_next=False)
    e_avg, sat_avg = _move(1000.0, ref_next=True)
    assert sat_sampled > 0.05 and sat_avg == 0.0
    assert e_avg < 0.1 * e_sampled
    assert e_avg < 2e-6


# ----------------------------------------------------------------------------- modes / reset


def test_coarse_only_holds_fine_stage_and_tracks_with_coarse() -> None:
    """coarse_only: the fine stage stays at y2_ref (here 20 um) and the coarse stage alone brings
    the end point to the target; the tracking is slower than the dual-stage loop."""
    rate = 2000.0
    y2ref = 2e-5
    cfg = dataclasses.replace(
        ctrl_cfg(mode="coarse_only"), null_motion=NullMotionConfig(y2_ref_m=y2ref)
    )
    ctrl, plant = make(cfg, plant_cfg(), rate, y2=y2ref)
    run = closed_loop(ctrl, plant, int(0.2 * rate), Ref(position=1e-5))
    assert np.max(np.abs(run.y2 - y2ref)) < 1e-12
    assert run.y1[-1] + run.y2[-1] == pytest.approx(1e-5, abs=1e-12)
    dual, plant = make(ctrl_cfg(), plant_cfg(), rate)
    run_d = closed_loop(dual, plant, int(0.2 * rate), Ref(position=1e-5))
    k = int(0.01 * rate)
    e_co = abs(run.y1[k] + run.y2[k] - 1e-5)
    e_du = abs(run_d.y1[k] + run_d.y2[k] - 1e-5)
    assert e_du < 0.1 * e_co


def test_bumpless_reset_at_rest_under_holding_input() -> None:
    """Controller A holds the stages against constant disturbances; a new controller B reset
    with the measured positions and the applied input takes over without a bump, while a reset
    that ignores the holding input bumps the command by the full disturbance."""
    rate = 2000.0
    pc = plant_cfg(coarse=step_dist(0.1), fine=step_dist(-0.05))
    ctrl_a, plant = make(ctrl_cfg(), pc, rate)
    closed_loop(ctrl_a, plant, 400, Ref(position=1e-5))
    u_hold = plant.applied
    y1, y2 = plant.measure().y1, plant.measure().y2
    ref = Ref(position=y1 + y2)
    b = PCSMCController(NOMINAL, ctrl_cfg(), 1.0 / rate)
    b.reset(y1, y2, *u_hold)
    run = closed_loop(b, plant, 200, ref)
    assert np.max(np.abs(run.u - np.array(u_hold))) < 1e-6
    assert np.max(np.abs(run.y1 + run.y2 - ref.position)) < 1e-10
    c = PCSMCController(NOMINAL, ctrl_cfg(), 1.0 / rate)
    c.reset(y1, y2)
    out = c.step(y1, y2, None, None, ref)
    assert abs(out.u[0] - u_hold[0]) > 0.05


def test_first_step_resets_and_applied_overrides_stored_command() -> None:
    ctrl = PCSMCController(NOMINAL, ctrl_cfg(), 1e-3)
    out = ctrl.step(1e-3, 0.0, 0.0, 0.0, Ref(position=1e-3))
    assert out.u == (0.0, 0.0)  # no history -> at rest on the reference: nothing to do
    # the stage applied 0.5 instead of 0 over the last period while it did not move: the
    # observer sees psi = -0.5 on the coarse stage
    out = ctrl.step(1e-3, 0.0, 0.0, 0.0, Ref(position=1e-3), applied=(0.5, 0.0))
    assert out.internals[IDX["psi_raw1"]] == pytest.approx(-0.5, abs=1e-9)


# ----------------------------------------------------------------------------- batch


@pytest.mark.parametrize(
    "cfg",
    [
        ctrl_cfg(),
        ctrl_cfg(observer=False),
        ctrl_cfg(null_motion=False),
        ctrl_cfg(mode="coarse_only"),
        dataclasses.replace(ctrl_cfg(mode="coarse_only"), gain_design="discrete"),
        dataclasses.replace(ctrl_cfg(), gain_design="discrete"),
        dataclasses.replace(ctrl_cfg(), observer=ObserverConfig(q_order=3, q_cutoff_hz=80.0)),
        # raw estimate (no Q filter): unstable for unequal gain errors, fine for this test
        dataclasses.replace(ctrl_cfg(), observer=ObserverConfig(q_order=0), on_unstable="ignore"),
    ],
    ids=["default", "no-observer", "no-null", "coarse-only", "coarse-disc", "disc", "q3", "q0"],
)
@pytest.mark.parametrize("velocity", [True, False], ids=["measured-v", "position-only"])
def test_batch_equals_scalar(cfg: ControllerConfig, velocity: bool) -> None:
    """The batch controller gives the scalar controller's outputs element by element."""
    rng = np.random.default_rng(3)
    nb, n = 4, 60
    dt = 1e-3
    scalars = [PCSMCController(NOMINAL, cfg, dt) for _ in range(nb)]
    batch = BatchPCSMCController(NOMINAL, cfg, dt, nb)
    y0 = rng.normal(0, 1e-4, (2, nb))
    batch.reset(y0[0], y0[1], u1=[0.1, 0.0, -0.2, 0.3], u2=0.05)
    for i, s in enumerate(scalars):
        s.reset(y0[0, i], y0[1, i], [0.1, 0.0, -0.2, 0.3][i], 0.05)
    for _ in range(n):
        y = rng.normal(0, 1e-4, (2, nb))
        v = rng.normal(0, 1e-2, (2, nb))
        ref = Ref(*rng.normal(0, [1e-4, 1e-2, 1.0]))
        nxt = Ref(*rng.normal(0, [1e-4, 1e-2, 1.0])) if rng.random() < 0.5 else None
        vb = (v[0], v[1]) if velocity else (None, None)
        out = batch.step(y[0], y[1], *vb, ref, ref_next=nxt)
        for i, s in enumerate(scalars):
            vi = (v[0, i], v[1, i]) if velocity else (None, None)
            o = s.step(y[0, i], y[1, i], *vi, ref, ref_next=nxt)
            np.testing.assert_allclose(out.u[i], o.u, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(out.internals[i], o.internals, rtol=1e-11, atol=1e-12)
            assert out.saturated[i] == (o.status is ControlStatus.SATURATED)


def test_batch_rejects_wrong_shapes_and_nan() -> None:
    batch = BatchPCSMCController(NOMINAL, ctrl_cfg(), 1e-3, 3)
    with pytest.raises(InputError, match=r"y1: shape \(2,\)"):
        batch.step(np.zeros(2), np.zeros(3), None, None, REST)
    with pytest.raises(InputError, match="v2"):
        batch.step(np.zeros(3), np.zeros(3), np.zeros(3), np.full(3, np.nan), REST)
    with pytest.raises(InputError, match=r"ref\.position"):
        batch.step(np.zeros(3), np.zeros(3), None, None, Ref(position=np.zeros(4)))  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="batch_size"):
        BatchPCSMCController(NOMINAL, ctrl_cfg(), 1e-3, 0)


# ----------------------------------------------------------------------------- bad inputs


def test_bad_measurements_raise_naming_the_quantity() -> None:
    ctrl = PCSMCController(NOMINAL, ctrl_cfg(), 1e-3)
    with pytest.raises(InputError, match="y1 = nan"):
        ctrl.step(math.nan, 0.0, None, None, REST)
    with pytest.raises(InputError, match="y2 = inf"):
        ctrl.step(0.0, math.inf, None, None, REST)
    with pytest.raises(InputError, match="v2"):
        ctrl.step(0.0, 0.0, 0.0, math.nan, REST)
    with pytest.raises(InputError, match="v1, v2"):
        ctrl.step(0.0, 0.0, 0.0, None, REST)
    with pytest.raises(InputError, match=r"ref\.acceleration"):
        ctrl.step(0.0, 0.0, None, None, Ref(acceleration=math.nan))
    with pytest.raises(InputError, match="applied"):
        ctrl.step(0.0, 0.0, None, None, REST, applied=(0.0,))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="u1"):
        ctrl.reset(0.0, 0.0, u1=math.nan)
    with pytest.raises(InputError, match="y1 = None"):
        ctrl.step(None, 0.0, None, None, REST)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="v1 = '1'"):
        ctrl.step(0.0, 0.0, "1", 0.0, REST)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"ref = 0\.0"):
        ctrl.step(0.0, 0.0, None, None, 0.0)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"ref_next\.velocity"):
        ctrl.step(0.0, 0.0, None, None, REST, ref_next=Ref(velocity=math.inf))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"lambda_end": 0.0}, "lambda_end"),
        ({"p_coarse": -5.0}, "p_coarse"),
        ({"lambda_coarse": math.nan}, "lambda_coarse"),
        ({"mode": "fine_only"}, "mode"),
        ({"velocity_source": "guess"}, "velocity_source"),
        ({"on_unstable": "pray"}, "on_unstable"),
        ({"gain_design": "magic"}, "gain_design"),
        ({"stability_gain_tolerance": 2.0}, "stability_gain_tolerance"),
    ],
)
def test_bad_configuration_raises_naming_the_field(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ConfigurationError, match=name):
        ControllerConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_nested_and_constructor_arguments() -> None:
    with pytest.raises(ConfigurationError, match="q_cutoff_hz"):
        ObserverConfig(q_cutoff_hz=0.0)
    with pytest.raises(ConfigurationError, match="q_order"):
        ObserverConfig(q_order=7)
    with pytest.raises(ConfigurationError, match="kp"):
        NullMotionConfig(kp=-1.0)
    with pytest.raises(ConfigurationError, match="dt"):
        PCSMCController(NOMINAL, ctrl_cfg(), 0.0)
    with pytest.raises(ConfigurationError, match="dt"):
        PCSMCController(NOMINAL, ctrl_cfg(), math.nan)
    with pytest.raises(ConfigurationError, match="nominal"):
        PCSMCController("paper", ctrl_cfg(), 1e-3)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="b"):
        StageModel(a=1.0, b=0.0)


# ----------------------------------------------------------------------------- stability


def test_stability_check_refuses_paper_gains_at_500_hz_and_accepts_1_khz() -> None:
    cfg = ctrl_cfg()
    with pytest.raises(StabilityError, match="spectral radius"):
        PCSMCController(NOMINAL, cfg, 1.0 / 500.0)
    rep = check_stability(NOMINAL, cfg, 1e-3)
    assert rep.stable and rep.spectral_radius < 0.96
    assert rep.lambda_dt == pytest.approx(0.5)
    warn_cfg = dataclasses.replace(cfg, on_unstable="warn")
    with pytest.warns(RuntimeWarning, match="UNSTABLE CONTROLLER"):
        PCSMCController(NOMINAL, warn_cfg, 1.0 / 500.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ignored = PCSMCController(NOMINAL, dataclasses.replace(cfg, on_unstable="ignore"), 2e-3)
    assert ignored.stability is None
    # halved end-point gains and Q(s) at 50 Hz are stable at 500 Hz (the recommendation for
    # 500 Hz nodes); the halved gains with the default 100 Hz observer are not (b +- 30 %)
    half = dataclasses.replace(cfg, lambda_end=250.0, p_end=250.0)
    assert not check_stability(NOMINAL, half, 1.0 / 500.0, on_unstable="ignore").stable
    half = dataclasses.replace(half, observer=ObserverConfig(q_cutoff_hz=50.0))
    assert check_stability(NOMINAL, half, 1.0 / 500.0).stable


def test_rule_of_thumb_lambda_dt_below_one() -> None:
    """PD with measured velocity, no observer, nominal plant: the bound is lambda_end dt < 1
    (derived in docs/controller.md from the Jury test); the numerical bound agrees within 2 %."""
    cfg = dataclasses.replace(
        ctrl_cfg(observer=False, null_motion=False, velocity_source="measured"),
        stability_gain_tolerance=0.0,
        on_unstable="ignore",
    )
    for dt in (1e-3, 2e-4):
        lam = max_stable_gain(NOMINAL, cfg, dt)
        assert lam * dt == pytest.approx(1.0, rel=0.02)


@pytest.mark.parametrize("velocity", [True, False], ids=["measured-v", "position-only"])
def test_stability_prediction_matches_simulation(velocity: bool) -> None:
    """Gains just inside / outside the predicted bound (1 kHz, b of the true plant 30 % high)
    converge / diverge in closed loop with the real plant."""
    rate = 1000.0
    true = DualStageModel(StageModel(2.146, B1 * 1.3), StageModel(2.695, B2 * 1.3))
    base = dataclasses.replace(
        ctrl_cfg(velocity_source="measured" if velocity else "estimated"), on_unstable="ignore"
    )
    lam_max = max_stable_gain(NOMINAL, base, 1.0 / rate, plant=true)
    assert 500.0 < lam_max < 1100.0
    for factor, stable in ((0.9, True), (1.1, False)):
        lam = lam_max * factor
        cfg = dataclasses.replace(base, lambda_end=lam, p_end=lam)
        rep = check_stability(NOMINAL, cfg, 1.0 / rate, plant=true)
        assert rep.stable is stable
        ctrl = PCSMCController(NOMINAL, cfg, 1.0 / rate)
        plant = DualStagePlant(plant_cfg(velocity=velocity, true=true), 1.0 / rate, y2=1e-9)
        run = closed_loop(ctrl, plant, 300)
        e = np.abs(run.y1 + run.y2)
        if stable:
            assert np.max(e[-50:]) < 1e-3 * 1e-9
        else:  # grows until the inputs saturate (a limit cycle far above the initial offset)
            assert np.max(e[-50:]) > 1e3 * 1e-9
            assert run.saturated[-50:].any()
