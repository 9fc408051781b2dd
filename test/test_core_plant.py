"""Dual-stage plant (eqs 3/20): exact ZOH, sub-step accuracy, friction, stops, encoder, batch."""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable

import numpy as np
import pytest

from dualstage_ros.core.errors import ConfigurationError, DualStageError, InputError
from dualstage_ros.core.model import StageModel
from dualstage_ros.core.perturbation import (
    FrictionConfig,
    PerturbationConfig,
    SineDisturbanceConfig,
    StagePerturbation,
    StagePerturbationConfig,
    StepDisturbanceConfig,
)
from dualstage_ros.core.plant import (
    BatchPlant,
    DualStagePlant,
    EncoderConfig,
    PlantConfig,
    PlantStatus,
    phi1,
    phi2,
)
from dualstage_ros.core.spec import flat_specs, from_flat

OFF = PerturbationConfig(enabled=False)


def _pert(
    coarse: StagePerturbationConfig | None = None, fine: StagePerturbationConfig | None = None
) -> PerturbationConfig:
    """A perturbation set with only the given stages perturbed."""
    return PerturbationConfig(
        coarse=coarse or StagePerturbationConfig(), fine=fine or StagePerturbationConfig()
    )


def _exact(a: float, b: float, y0: float, v0: float, w: float, t: float) -> tuple[float, float]:
    """Closed-form solution of y'' + a y' = b w (constant w) from (y0, v0) after t."""
    c = b * w / a
    return y0 + c * t + (v0 - c) * (1.0 - math.exp(-a * t)) / a, c + (v0 - c) * math.exp(-a * t)


def _rk4(
    a: float,
    b: float,
    force: Callable[[float, float], float],
    inputs: list[float],
    dt: float,
    sub: int,
) -> list[tuple[float, float]]:
    """Fine-step RK4 of y'' + a y' = b (u_k + force(t, v)), u_k held over [k dt, (k+1) dt)."""
    y = v = 0.0
    h = dt / sub
    out = []
    for k, u in enumerate(inputs):
        for i in range(sub):
            t = k * dt + i * h

            def f(tt: float, vv: float, u: float = u) -> float:
                return -a * vv + b * (u + force(tt, vv))

            k1y, k1v = v, f(t, v)
            k2y, k2v = v + 0.5 * h * k1v, f(t + 0.5 * h, v + 0.5 * h * k1v)
            k3y, k3v = v + 0.5 * h * k2v, f(t + 0.5 * h, v + 0.5 * h * k2v)
            k4y, k4v = v + h * k3v, f(t + h, v + h * k3v)
            y += h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        out.append((y, v))
    return out


# -- ZOH ------------------------------------------------------------------------------------


def test_phi_functions_match_direct_formulas_and_series() -> None:
    for x in (1e-8, 1e-3, 0.1, 0.49, 0.5, 0.51, 2.0, 30.0):
        assert phi1(x) == pytest.approx((1.0 - math.exp(-x)) / x, rel=1e-12 if x > 1e-3 else 1e-6)
        if x >= 0.01:
            direct = (x - 1.0 + math.exp(-x)) / (x * x)
            assert phi2(x) == pytest.approx(direct, rel=1e-9)
    assert phi1(0.0) == 1.0 and phi2(0.0) == 0.5
    # small-x series vs Taylor expansion 1/2 - x/6 + x^2/24
    x = 1e-4
    assert phi2(x) == pytest.approx(0.5 - x / 6 + x * x / 24, rel=1e-15)


@pytest.mark.parametrize("substeps", [1, 7])
def test_zoh_is_exact_for_constant_input_without_nonlinear_terms(substeps: int) -> None:
    cfg = PlantConfig(perturbation=OFF, substeps=substeps, fine_stroke_m=1.0)
    dt = 1e-3
    p = DualStagePlant(cfg, dt, y1=0.001, y2=-0.0002)
    u1, u2 = 0.7, -0.35
    for _ in range(400):
        assert p.step(u1, u2) is PlantStatus.OK
    y1, v1, y2, v2 = p.state
    t = 400 * dt
    e1 = _exact(2.146, 10.93, 0.001, 0.0, u1, t)
    e2 = _exact(2.695, 40.97, -0.0002, 0.0, u2, t)
    assert y1 == pytest.approx(e1[0], rel=1e-13) and v1 == pytest.approx(e1[1], rel=1e-13)
    assert y2 == pytest.approx(e2[0], rel=1e-13) and v2 == pytest.approx(e2[1], rel=1e-13)
    assert p.t == pytest.approx(t, abs=1e-15)
    assert p.perturbation == (0.0, 0.0)


def test_zoh_piecewise_constant_input_matches_closed_form_per_interval() -> None:
    cfg = PlantConfig(perturbation=OFF, coarse=StageModel(a=5.0, b=20.0), substeps=3)
    dt = 2e-3
    p = DualStagePlant(cfg, dt)
    rng = random.Random(3)
    y, v = 0.0, 0.0
    for _ in range(200):
        u = rng.uniform(-1.0, 1.0)
        p.step(u, 0.0)
        y, v = _exact(5.0, 20.0, y, v, u, dt)
        assert p.state[0] == pytest.approx(y, rel=1e-12, abs=1e-15)
        # v is a difference of terms of size b/a = 4 m/s: machine precision is ~1e-15 of it
        assert p.state[1] == pytest.approx(v, rel=1e-12, abs=1e-14)


def test_substeps_do_not_change_the_exact_linear_solution() -> None:
    ends = []
    for n in (1, 2, 10):
        p = DualStagePlant(PlantConfig(perturbation=OFF, substeps=n), 5e-4)
        for k in range(100):
            p.step(math.sin(0.1 * k), 0.01 * math.cos(0.2 * k))
        ends.append(p.state)
    for other in ends[1:]:
        assert other == pytest.approx(ends[0], rel=1e-12, abs=1e-18)


# -- sub-step accuracy against a fine-step reference ----------------------------------------


def _sliding_case() -> tuple[PlantConfig, StagePerturbation, list[float], float]:
    coarse = StagePerturbationConfig(
        friction=FrictionConfig(
            coulomb=0.05, stribeck=0.05, stribeck_velocity_mps=2e-3, viscous=0.2
        ),
        sine=SineDisturbanceConfig(amplitude=0.1, frequency_hz=40.0, phase_rad=0.3),
    )
    cfg = PlantConfig(perturbation=_pert(coarse=coarse))
    sp = StagePerturbation(coarse)
    dt = 1e-3
    inputs = [0.5 + 0.3 * math.sin(2 * math.pi * 20 * k * dt) for k in range(50)]
    return cfg, sp, inputs, dt


def test_substep_integration_converges_to_rk4_reference() -> None:
    """Stribeck + viscous friction and a 40 Hz sine disturbance during a one-way move (no
    reversal, so the friction law is smooth): the plant converges to RK4 at 1/100 sub-step."""
    cfg0, sp, inputs, dt = _sliding_case()

    def force(t: float, v: float) -> float:
        # sliding law for v >= 0 (the move never reverses); the v -> 0+ limit is break-away
        level = sp.coulomb + sp.stribeck * math.exp(-v * v * sp.stribeck_inv2)
        return -level - sp.viscous * v + sp.disturbance(t)

    errors: dict[int, float] = {}
    verrors: dict[int, float] = {}
    for n in (1, 2, 4):
        ref = _rk4(2.146, 10.93, force, inputs, dt, sub=100 * n)
        p = DualStagePlant(PlantConfig(perturbation=cfg0.perturbation, substeps=n), dt)
        err = verr = 0.0
        for u, (yr, vr) in zip(inputs, ref, strict=True):
            p.step(u, 0.0)
            assert p.state[1] > 0.0  # really one-way
            err = max(err, abs(p.state[0] - yr))
            verr = max(verr, abs(p.state[1] - vr))
        errors[n] = err
        verrors[n] = verr
    assert p.state[0] > 5e-3  # a real move (metres)
    assert errors[1] < 1e-5
    assert errors[2] < errors[1] / 4.0
    assert errors[4] < errors[2] / 2.0
    assert errors[4] < 2e-8  # 20 nm over a 7 mm move at 1 kHz with 4 sub-steps
    assert verrors[4] < verrors[1] / 20.0 and verrors[4] < 2e-6


def test_coulomb_stop_is_solved_exactly_inside_the_substep() -> None:
    """Coulomb + viscous friction: accelerate, then coast to a stop. The stop instant and
    position are the closed-form ones and the stage then stays at rest (no chatter)."""
    fc, kv = 0.1, 0.3
    coarse = StagePerturbationConfig(friction=FrictionConfig(coulomb=fc, viscous=kv))
    cfg = PlantConfig(perturbation=_pert(coarse=coarse), substeps=1)
    a, b = 2.146 + 10.93 * kv, 10.93
    dt = 1e-3
    p = DualStagePlant(cfg, dt)
    for _ in range(20):
        p.step(1.0, 0.0)
    y0, v0 = _exact(a, b, 0.0, 0.0, 1.0 - fc, 20 * dt)
    assert p.state[0] == pytest.approx(y0, rel=1e-12)
    assert p.state[1] == pytest.approx(v0, rel=1e-12)
    # coast: w = -fc until v = 0 at t* = ln((v0 - c) / -c) / a, c = -b fc / a
    c = -b * fc / a
    t_stop = math.log((v0 - c) / -c) / a
    y_stop = _exact(a, b, y0, v0, -fc, t_stop)[0]
    vels = []
    for _ in range(200):
        p.step(0.0, 0.0)
        vels.append(p.state[1])
    k_stop = next(i for i, v in enumerate(vels) if v == 0.0)
    assert k_stop == math.floor(t_stop / dt)  # stops inside step k_stop
    assert all(v > 0.0 for v in vels[:k_stop]) and all(v == 0.0 for v in vels[k_stop:])
    assert p.state[0] == pytest.approx(y_stop, rel=1e-12)
    assert p.perturbation[0] == 0.0  # at rest with zero drive the holding friction is zero


# -- friction stick ---------------------------------------------------------------------------


@pytest.mark.parametrize("stribeck", [0.0, 0.04])
def test_small_input_does_not_move_a_stage_with_coulomb_friction(stribeck: float) -> None:
    fc = 0.05
    stage = StagePerturbationConfig(friction=FrictionConfig(coulomb=fc, stribeck=stribeck))
    cfg = PlantConfig(perturbation=_pert(coarse=stage, fine=stage))
    brk = fc + stribeck
    p = DualStagePlant(cfg, 1e-3, y1=0.002, y2=1e-4)
    for k in range(300):  # below break-away, sign changing, never moves (no chatter)
        u = 0.95 * brk * math.sin(0.05 * k)
        p.step(u, -u)
        assert p.state == (0.002, 0.0, 1e-4, 0.0)
        assert p.perturbation == pytest.approx((-u, u), abs=1e-15)  # holding friction
    p.step(1.05 * brk, -1.05 * brk)  # just above break-away: both stages move
    y1, v1, y2, v2 = p.state
    assert v1 > 0.0 and y1 > 0.002 and v2 < 0.0 and y2 < 1e-4


def test_friction_reversal_under_oscillating_input_does_not_chatter() -> None:
    """A 5 Hz sine input above break-away: the stage sticks until the drive exceeds the
    break-away level, then slides and reverses once per half period. The sign of the velocity
    (-1, 0, +1) changes only at those events, never back and forth (no chattering)."""
    stage = StagePerturbationConfig(friction=FrictionConfig(coulomb=0.1, stribeck=0.05))
    p = DualStagePlant(PlantConfig(perturbation=_pert(coarse=stage), substeps=1), 1e-3)
    vels = []
    for k in range(400):  # two periods
        p.step(0.3 * math.sin(2 * math.pi * 5 * k * 1e-3), 0.0)
        vels.append(p.state[1])
    assert max(vels) > 1e-3 and min(vels) < -1e-3  # it does slide both ways
    sign = [(v > 0.0) - (v < 0.0) for v in vels]
    changes = [k for k in range(1, len(sign)) if sign[k] != sign[k - 1]]
    assert 3 <= len(changes) <= 5  # break-away + one reversal per half period
    assert all(b - a > 50 for a, b in itertools.pairwise(changes))
    # it starts stuck: 0.3 sin(2 pi 5 t) first exceeds the 0.15 break-away at t = 1/60 s
    assert sign[: changes[0]] == [0] * changes[0] and changes[0] == pytest.approx(17, abs=1)


# -- stops and saturation --------------------------------------------------------------------


def test_fine_stroke_limit_is_hit_clamped_and_reported() -> None:
    stroke = 2e-4
    p = DualStagePlant(PlantConfig(perturbation=OFF, fine_stroke_m=stroke), 1e-3)
    statuses = [p.step(0.0, 1.0) for _ in range(30)]
    first = statuses.index(PlantStatus.FINE_AT_LIMIT)
    assert all(s is PlantStatus.OK for s in statuses[:first])
    assert all(s is PlantStatus.FINE_AT_LIMIT for s in statuses[first:])
    # free motion would have reached the stroke at t_hit: check it is the step of the hit
    t_hit = next(k for k in range(1, 100) if _exact(2.695, 40.97, 0, 0, 1.0, k * 1e-3)[0] > stroke)
    assert first == t_hit - 1
    assert p.state[2] == stroke and p.state[3] == 0.0  # clamped, inelastic
    assert p.at_fine_limit and p.fine_limit_hits == 30 - first
    # pulled back it leaves the stop and goes to the other one
    statuses = [p.step(0.0, -1.0) for _ in range(60)]
    assert statuses[0] is PlantStatus.OK and p.state[2] == -stroke
    assert statuses[-1] is PlantStatus.FINE_AT_LIMIT
    assert p.end_point == p.state[0] + p.state[2]


def test_inputs_beyond_one_are_saturated() -> None:
    cfg = PlantConfig(perturbation=OFF, fine_stroke_m=1.0)
    p, q = DualStagePlant(cfg, 1e-3), DualStagePlant(cfg, 1e-3)
    for _ in range(50):
        assert p.step(7.5, -3.0) is PlantStatus.INPUT_SATURATED
        assert q.step(1.0, -1.0) is PlantStatus.OK
    assert p.state == q.state
    assert p.applied == (1.0, -1.0)
    p.step(0.25, -1.0)
    assert p.applied == (0.25, -1.0)


# -- disturbances ---------------------------------------------------------------------------


def test_step_disturbance_timing_and_equivalence_to_input() -> None:
    step = StepDisturbanceConfig(amplitude=0.2, time_s=0.0103, duration_s=0.005)
    cfg = PlantConfig(perturbation=_pert(coarse=StagePerturbationConfig(step=step)), substeps=4)
    p = DualStagePlant(cfg, 1e-3)
    psi = []
    for _ in range(20):
        p.step(0.1, 0.0)
        psi.append(p.perturbation[0])
    # sub-step midpoints of step k: k dt + (i + 0.5) dt / 4; on from 0.0103, off from 0.0153
    assert psi[:10] == [0.0] * 10
    assert psi[10] == pytest.approx(0.75 * 0.2)
    assert psi[11:15] == pytest.approx([0.2] * 4)
    assert psi[15] == pytest.approx(0.25 * 0.2)
    assert psi[16:] == [0.0] * 4
    assert p.perturbation[1] == 0.0
    # a constant disturbance acts exactly like the same extra input
    d = StepDisturbanceConfig(amplitude=-0.3, time_s=0.0)
    pd = DualStagePlant(PlantConfig(perturbation=_pert(fine=StagePerturbationConfig(step=d))), 1e-3)
    pu = DualStagePlant(PlantConfig(perturbation=OFF), 1e-3)
    for _ in range(40):
        pd.step(0.2, 0.35)
        pu.step(0.2, 0.05)
    assert pd.state == pytest.approx(pu.state, rel=1e-14, abs=1e-18)


def test_sine_disturbance_is_sampled_at_substep_midpoints() -> None:
    sine = SineDisturbanceConfig(amplitude=0.1, frequency_hz=25.0, phase_rad=0.5)
    cfg = PlantConfig(perturbation=_pert(fine=StagePerturbationConfig(sine=sine)), substeps=1)
    p = DualStagePlant(cfg, 1e-3)
    sp = p.stage_perturbations[1]
    for k in range(80):
        p.step(0.0, 0.0)
        t_mid = (k + 0.5) * 1e-3
        assert p.perturbation[1] == pytest.approx(0.1 * math.sin(2 * math.pi * 25 * t_mid + 0.5))
        assert p.perturbation[1] == pytest.approx(sp.disturbance(t_mid))
    t = np.linspace(0, 0.1, 57)
    assert sp.disturbance_array(t) == pytest.approx([sp.disturbance(x) for x in t], abs=1e-15)


def test_perturbation_evaluators_and_disabled_switch() -> None:
    cfg = PerturbationConfig()  # defaults: friction and disturbances on both stages
    sp = StagePerturbation(cfg.coarse)
    assert sp.has_friction and sp.friction(0.0, 0.5 * sp.breakaway) == -0.5 * sp.breakaway
    assert sp.friction(0.0, 2.0 * sp.breakaway) == -sp.breakaway
    assert sp.friction(0.01, 0.0) == pytest.approx(-sp.coulomb - sp.viscous * 0.01)
    assert sp.sliding_friction(np.array([-0.01, 0.01])) == pytest.approx(
        [sp.coulomb + sp.viscous * 0.01, -sp.coulomb - sp.viscous * 0.01]
    )
    off = StagePerturbation(cfg.coarse, enabled=False)
    assert not off.has_friction and off.disturbance(0.05) == 0.0
    # the defaults stay within the actuator authority and are not trivial
    for stage in (cfg.coarse, cfg.fine):
        peak = stage.friction.breakaway + abs(stage.step.amplitude) + abs(stage.sine.amplitude)
        assert 0.05 < peak < 0.25
    # disabled: the plant is the ideal one
    a = DualStagePlant(PlantConfig(perturbation=PerturbationConfig(enabled=False)), 1e-3)
    b = DualStagePlant(PlantConfig(perturbation=OFF), 1e-3)
    for _ in range(30):
        a.step(0.4, 0.1)
        b.step(0.4, 0.1)
    assert a.state == b.state


# -- encoder ---------------------------------------------------------------------------------


def test_encoder_quantization() -> None:
    q = 1e-6
    cfg = PlantConfig(perturbation=OFF, encoder=EncoderConfig(resolution_m=q))
    p = DualStagePlant(cfg, 1e-3, y1=3.3e-6, y2=-2.7e-6)
    m = p.measure()
    assert m.y1 == pytest.approx(3e-6, abs=1e-18) and m.y2 == pytest.approx(-3e-6, abs=1e-18)
    for _ in range(50):
        p.step(0.05, -0.01)
        m = p.measure()
        y1, v1, y2, v2 = p.state
        assert abs(m.y1 - y1) <= q / 2 + 1e-18 and abs(m.y2 - y2) <= q / 2 + 1e-18
        assert abs(m.y1 / q - round(m.y1 / q)) < 1e-6
        assert m.v1 == v1 and m.v2 == v2  # velocities are not quantized


def test_encoder_noise_is_seeded_repeatable_and_gaussian() -> None:
    sigma = 2e-7
    enc = EncoderConfig(noise_std_m=sigma, velocity_noise_std_mps=1e-4, seed=42)
    cfg = PlantConfig(perturbation=OFF, encoder=enc)
    p, q = DualStagePlant(cfg, 1e-3), DualStagePlant(cfg, 1e-3)
    other = DualStagePlant(
        PlantConfig(perturbation=OFF, encoder=EncoderConfig(noise_std_m=sigma, seed=43)), 1e-3
    )
    n1, n2, v1 = [], [], []
    for _ in range(3000):
        m = p.measure()
        assert m == p.measure() == q.measure()  # repeatable at the same step, same seed
        assert m.y1 != other.measure().y1
        n1.append(m.y1)
        n2.append(m.y2)
        assert m.v1 is not None
        v1.append(m.v1)
        for plant in (p, q, other):
            plant.step(0.0, 0.0)
    n1a, n2a = np.array(n1), np.array(n2)
    assert np.std(n1a) == pytest.approx(sigma, rel=0.06)
    assert np.std(n2a) == pytest.approx(sigma, rel=0.06)
    assert abs(np.mean(n1a)) < 4 * sigma / math.sqrt(3000)
    assert abs(np.corrcoef(n1a, n2a)[0, 1]) < 0.06
    assert np.std(v1) == pytest.approx(1e-4, rel=0.06)
    assert p.state == (0.0, 0.0, 0.0, 0.0)  # noise is in the measurement only


def test_position_only_measurement() -> None:
    cfg = PlantConfig(encoder=EncoderConfig(velocity=False))
    p = DualStagePlant(cfg, 1e-3, y1=0.01)
    p.step(1.0, 0.0)
    m = p.measure()
    assert m.v1 is None and m.v2 is None
    assert m.y1 == p.state[0] and m.t == pytest.approx(1e-3)


# -- batch ---------------------------------------------------------------------------------


def _random_config(rng: random.Random, rich: bool) -> PlantConfig:
    def stage() -> StagePerturbationConfig:
        return StagePerturbationConfig(
            friction=FrictionConfig(
                coulomb=rng.uniform(0.0, 0.1),
                stribeck=rng.uniform(0.0, 0.05) if rich else 0.0,
                stribeck_velocity_mps=rng.uniform(2e-4, 2e-3),
                viscous=rng.uniform(0.0, 0.2),
            ),
            step=StepDisturbanceConfig(
                amplitude=rng.uniform(-0.1, 0.1), time_s=rng.uniform(0.0, 0.05)
            ),
            sine=SineDisturbanceConfig(
                amplitude=rng.uniform(-0.1, 0.1) if rich else 0.0,
                frequency_hz=rng.uniform(1.0, 50.0),
            ),
        )

    return PlantConfig(
        coarse=StageModel(a=2.146 * rng.uniform(0.7, 1.3), b=10.93 * rng.uniform(0.7, 1.3)),
        fine=StageModel(a=2.695 * rng.uniform(0.7, 1.3), b=40.97 * rng.uniform(0.7, 1.3)),
        fine_stroke_m=rng.uniform(5e-5, 5e-4),
        perturbation=PerturbationConfig(enabled=rng.random() > 0.1, coarse=stage(), fine=stage()),
        encoder=EncoderConfig(
            resolution_m=rng.choice([0.0, 1e-7]),
            noise_std_m=rng.choice([0.0, 5e-8]),
            velocity_noise_std_mps=rng.choice([0.0, 1e-5]),
            seed=rng.randrange(1000),
        ),
    )


@pytest.mark.parametrize("rich", [False, True])
def test_batch_equals_scalar_for_each_member(rich: bool) -> None:
    """Random members (mismatched a, b, friction with reversals, stops, disturbances, noise).
    Without Stribeck and sine terms the batch is bit-identical; with them numpy's exp/sin may
    differ from math's in the last bit."""
    rng = random.Random(7 if rich else 8)
    cfgs = [_random_config(rng, rich) for _ in range(12)]
    dt = 1e-3
    y1 = [rng.uniform(-0.01, 0.01) for _ in cfgs]
    batch = BatchPlant(cfgs, dt, y1=np.array(y1), y2=0.0)
    singles = [DualStagePlant(c, dt, y1=y, y2=0.0) for c, y in zip(cfgs, y1, strict=True)]
    tol = 1e-13 if rich else 0.0
    mtol = max(tol, 1e-14)  # the noise uses numpy's log/cos/sin in the batch
    hits = 0
    for k in range(150):
        u1 = np.array([1.3 * math.sin(0.07 * k + i) for i in range(len(cfgs))])
        u2 = np.array([1.2 * math.cos(0.11 * k + 2 * i) for i in range(len(cfgs))])
        codes = batch.step(u1, u2)
        bm = batch.measure()
        states = batch.state
        psi = batch.perturbation
        for i, sp in enumerate(singles):
            st = sp.step(float(u1[i]), float(u2[i]))
            assert PlantStatus(int(codes[i])) is st
            m = sp.measure()
            got = (states[0][i], states[1][i], states[2][i], states[3][i])
            np.testing.assert_allclose(got, sp.state, rtol=tol, atol=tol * 1e-3)
            np.testing.assert_allclose((psi[0][i], psi[1][i]), sp.perturbation, rtol=0, atol=tol)
            assert bm.v1 is not None and bm.v2 is not None and m.v1 is not None
            np.testing.assert_allclose(
                (bm.y1[i], bm.y2[i], bm.v1[i], bm.v2[i]),
                (m.y1, m.y2, m.v1, m.v2),
                rtol=mtol,
                atol=mtol * 1e-3,
            )
            hits += st is PlantStatus.FINE_AT_LIMIT
    assert hits > 0  # the stops were exercised
    assert list(batch.fine_limit_hits) == [s.fine_limit_hits for s in singles]
    assert batch.t == pytest.approx(singles[0].t)


def test_batch_position_only_and_shape_errors() -> None:
    cfg = PlantConfig(encoder=EncoderConfig(velocity=False))
    batch = BatchPlant([cfg, cfg, cfg], 1e-3)
    batch.step(0.5, np.array([0.1, 0.2, 0.3]))
    m = batch.measure()
    assert m.v1 is None and m.v2 is None and m.y1.shape == (3,)
    with pytest.raises(InputError, match="u1"):
        batch.step(np.zeros(4), np.zeros(3))
    with pytest.raises(InputError, match=r"u2\[1\]"):
        batch.step(np.zeros(3), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ConfigurationError, match="substeps"):
        BatchPlant([cfg, PlantConfig(substeps=5, encoder=EncoderConfig(velocity=False))], 1e-3)
    with pytest.raises(ConfigurationError, match="velocity"):
        BatchPlant([cfg, PlantConfig()], 1e-3)
    with pytest.raises(ConfigurationError, match="configs"):
        BatchPlant([], 1e-3)
    with pytest.raises(ConfigurationError, match="y1"):
        BatchPlant([cfg, cfg], 1e-3, y1=np.zeros(3))


# -- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_raises_input_error(bad: float) -> None:
    p = DualStagePlant(PlantConfig(), 1e-3)
    with pytest.raises(InputError, match="u1, u2"):
        p.step(bad, 0.0)
    with pytest.raises(InputError):
        p.step(0.0, bad)
    assert p.k == 0 and p.state == (0.0, 0.0, 0.0, 0.0)  # a rejected input changes nothing


@pytest.mark.parametrize(
    ("values", "name"),
    [
        ({"fine_stroke_m": 0.0}, "fine_stroke_m"),
        ({"fine_stroke_m": -1e-3}, "fine_stroke_m"),
        ({"substeps": 0}, "substeps"),
        ({"coarse.b": -1.0}, "coarse.b"),
        ({"fine.a": 0.0}, "fine.a"),
        ({"y2_initial_m": 1e-3}, "y2_initial_m"),
        ({"perturbation.coarse.friction.coulomb": -0.1}, "coulomb"),
        (
            {"perturbation.fine.friction.coulomb": 0.8, "perturbation.fine.friction.stribeck": 0.5},
            "coulomb",
        ),
        ({"perturbation.fine.sine.frequency_hz": math.nan}, "frequency_hz"),
        ({"perturbation.coarse.step.amplitude": 1.5}, "amplitude"),
        ({"encoder.noise_std_m": -1e-9}, "noise_std_m"),
        ({"encoder.seed": -1}, "seed"),
    ],
)
def test_bad_configuration_raises_naming_the_field(values: dict[str, float], name: str) -> None:
    with pytest.raises(ConfigurationError, match=name):
        from_flat(PlantConfig, values)


def test_bad_constructor_arguments() -> None:
    for dt in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ConfigurationError, match="dt"):
            DualStagePlant(PlantConfig(), dt)
    with pytest.raises(ConfigurationError, match="y2"):
        DualStagePlant(PlantConfig(fine_stroke_m=1e-4), 1e-3, y2=2e-4)
    with pytest.raises(ConfigurationError, match="y1"):
        DualStagePlant(PlantConfig(), 1e-3, y1=math.nan)
    with pytest.raises(DualStageError):
        DualStagePlant("plant", 1e-3)  # type: ignore[arg-type]


def test_flat_parameter_names_and_round_trip() -> None:
    specs = flat_specs(PlantConfig)
    for name in (
        "coarse.a",
        "coarse.b",
        "fine.a",
        "fine.b",
        "fine_stroke_m",
        "substeps",
        "y1_initial_m",
        "y2_initial_m",
        "perturbation.enabled",
        "perturbation.coarse.friction.coulomb",
        "perturbation.fine.friction.stribeck",
        "perturbation.fine.friction.stribeck_velocity_mps",
        "perturbation.coarse.friction.viscous",
        "perturbation.coarse.step.amplitude",
        "perturbation.coarse.step.time_s",
        "perturbation.coarse.step.duration_s",
        "perturbation.fine.sine.amplitude",
        "perturbation.fine.sine.frequency_hz",
        "perturbation.fine.sine.phase_rad",
        "encoder.resolution_m",
        "encoder.noise_std_m",
        "encoder.velocity",
        "encoder.velocity_noise_std_mps",
        "encoder.seed",
    ):
        assert name in specs, name
    assert specs["fine.b"].default == 40.97 and specs["coarse.a"].default == 2.146
    cfg = from_flat(PlantConfig, {"fine.b": 30.0, "perturbation.fine.sine.amplitude": 0.2})
    assert cfg.fine.b == 30.0 and cfg.perturbation.fine.sine.amplitude == 0.2
    assert cfg.coarse == PlantConfig().coarse


def test_reset_restores_rest_state_and_counters() -> None:
    p = DualStagePlant(PlantConfig(y1_initial_m=0.003), 1e-3)
    assert p.state[0] == 0.003
    for _ in range(10):
        p.step(1.0, 1.0)
    p.reset(y1=0.001, y2=0.0, t0=2.0)
    assert p.state == (0.001, 0.0, 0.0, 0.0) and p.k == 0 and p.t == 2.0
    assert p.fine_limit_hits == 0 and p.applied == (0.0, 0.0)
