"""Offline closed loop: determinism, the documented loop order and sample times, the paper's
claims (observer, dual vs coarse-only, null motion) and the stability guard."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from dualstage_ros.core.controller import PCSMCController
from dualstage_ros.core.errors import StabilityError
from dualstage_ros.core.metrics import compute_metrics, detect_move
from dualstage_ros.core.plant import DualStagePlant
from dualstage_ros.core.simulate import SimConfig, sample_count, simulate
from dualstage_ros.core.spec import replace_flat
from dualstage_ros.core.trajectory import ReferenceGenerator, final_time, switching_time


def _cfg(
    rate: float = 5000.0,
    controller: dict[str, object] | None = None,
    plant: dict[str, object] | None = None,
    **top: object,
) -> SimConfig:
    """The project's configuration (as config/dualstage.yaml) with changes."""
    base = SimConfig()
    ctrl = replace_flat(
        base.controller,
        {"observer.q_cutoff_hz": 300.0} | (controller or {}),
    )
    pl = replace_flat(base.plant, plant) if plant else base.plant
    return dataclasses.replace(base, control_rate_hz=rate, controller=ctrl, plant=pl, **top)


def test_simulate_is_deterministic_and_uses_integer_nanosecond_sample_times() -> None:
    cfg = _cfg(rate=3000.0)  # period 333333 ns: t_k = k * period_ns * 1e-9, not k / rate
    a, b = simulate(cfg), simulate(cfg)
    for name in ("t", "y1", "y2", "yr", "vr", "ar", "u", "psi", "internals"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    k = np.arange(len(a))
    assert np.array_equal(a.t, k * 333333 * 1e-9)
    assert cfg.period_ns == 333333
    ref_end = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory).end_time
    assert len(a) == math.floor((ref_end + cfg.tail_s) * 1e9 / 333333) + 1
    assert a.t[-1] <= ref_end + cfg.tail_s < a.t[-1] + cfg.dt
    fixed = dataclasses.replace(cfg, duration_s=0.02)
    assert sample_count(fixed, ref_end) == 20_000_000 // 333333 + 1
    assert len(simulate(fixed)) == 61


def test_loop_order_is_measure_reference_controller_plant() -> None:
    """Replaying the documented order with fresh objects gives the identical run (what the
    lockstep nodes do)."""
    cfg = _cfg(duration_s=0.03)
    run = simulate(cfg)
    plant = DualStagePlant(cfg.plant, cfg.dt)
    ref = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory, t0=0.0, average_period_s=cfg.dt)
    ctrl = PCSMCController(cfg.nominal, cfg.controller, cfg.dt)
    for k in range(len(run)):
        t_k = k * cfg.period_ns * 1e-9
        m = plant.measure()
        r = ref.sample(t_k)
        out = ctrl.step(m.y1, m.y2, m.v1, m.v2, r)
        plant.step(*out.u)
        assert (m.y1, m.y2, r.position, r.acceleration) == (
            run.y1[k],
            run.y2[k],
            run.yr[k],
            run.ar[k],
        )
        assert out.u == (run.u[k, 0], run.u[k, 1])
        assert out.internals == tuple(run.internals[k])  # type: ignore[index]
    assert run.internal_labels == PCSMCController.INTERNAL_LABELS


def test_run_info_matches_the_closed_form_move_and_the_detector() -> None:
    cfg = _cfg()
    run = simulate(cfg)
    coarse, alpha = cfg.nominal.coarse, cfg.trajectory.alpha
    assert run.info["t_switch_s"] == pytest.approx(switching_time(coarse, 0.005, alpha), rel=1e-9)
    assert run.info["t_final_s"] == pytest.approx(final_time(coarse, 0.005, alpha), rel=1e-9)
    assert run.info["alpha"] == alpha
    # the signal-based detector (used for bags) agrees to well below a sample period
    mv = detect_move(run, coarse)
    assert abs(mv.t_switch_s - run.info["t_switch_s"]) < 0.05 * cfg.dt
    assert abs(mv.t_final_s - run.info["t_final_s"]) < 0.05 * cfg.dt
    assert mv.alpha == pytest.approx(alpha, rel=1e-6)
    assert run.yr[-1] == pytest.approx(0.005, abs=1e-12)


def test_observer_reduces_the_error_under_the_perturbation_set() -> None:
    on = compute_metrics(simulate(_cfg(controller={"null_motion.enabled": False})))
    off = compute_metrics(
        simulate(_cfg(controller={"null_motion.enabled": False, "observer.enabled": False}))
    )
    assert on.max_abs_error_m < 0.3 * off.max_abs_error_m
    assert on.rms_error_m < 0.2 * off.rms_error_m
    assert on.max_abs_error_after_m < 0.2 * off.max_abs_error_after_m
    assert on.settled and not off.settled  # 1 um band: only with the observer


def test_dual_stage_settles_faster_than_coarse_only_on_a_step() -> None:
    step = dict(reference="step", duration_s=0.08, plant={"perturbation.enabled": False})
    traj = replace_flat(SimConfig().trajectory, {"targets_m": [20e-6]})
    dual = simulate(dataclasses.replace(_cfg(**step), trajectory=traj))  # type: ignore[arg-type]
    coarse = simulate(
        dataclasses.replace(_cfg(controller={"mode": "coarse_only"}, **step), trajectory=traj)  # type: ignore[arg-type]
    )
    md, mc = compute_metrics(dual), compute_metrics(coarse)
    assert md.settled and mc.settled
    assert md.settle_time_s < 0.3 * mc.settle_time_s
    # theory (eq 28, double pole at -lambda): (1 + lambda t) exp(-lambda t) = 1 um / 20 um
    for m, lam in ((md, 500.0), (mc, 100.0)):
        t = 1.0 / lam
        for _ in range(50):  # Newton on f(t) = (1 + lam t) e^{-lam t} - 0.05
            f = (1.0 + lam * t) * math.exp(-lam * t) - 0.05
            t -= f / (-lam * lam * t * math.exp(-lam * t))
        assert m.settle_time_s == pytest.approx(t, rel=0.15)
    assert np.max(np.abs(coarse.y2)) < 1e-9  # the fine stage is held
    assert np.max(np.abs(dual.y2)) > 1e-6  # ... and used by the dual stage


def test_null_motion_keeps_the_fine_stage_near_neutral_without_hurting_the_end_point() -> None:
    run_nm = simulate(_cfg())
    run_without = simulate(_cfg(controller={"null_motion.enabled": False}))
    with_nm, without = compute_metrics(run_nm), compute_metrics(run_without)
    # with the period-average feedforward the switch no longer kicks the fine stage (max 9.6 ->
    # 2.0 um without null motion): null motion still halves its RMS offset from neutral
    rms_nm = float(np.sqrt(np.mean(run_nm.y2**2)))
    rms_without = float(np.sqrt(np.mean(run_without.y2**2)))
    assert rms_nm < 0.65 * rms_without
    assert with_nm.max_abs_fine_m < 0.8 * without.max_abs_fine_m
    assert with_nm.max_abs_error_m < 1.2 * without.max_abs_error_m
    assert with_nm.rms_error_m == pytest.approx(without.rms_error_m, rel=0.2)
    assert with_nm.control_effort == pytest.approx(without.control_effort, rel=0.05)


def test_gains_outside_the_stability_bound_are_refused_or_loudly_warned() -> None:
    # lambda_end * dt = 500 / 400 > 1: the discrete loop is unstable at 400 Hz
    with pytest.raises(StabilityError, match="stability"):
        simulate(_cfg(rate=400.0))
    cfg = _cfg(rate=400.0, controller={"on_unstable": "warn"}, duration_s=0.01)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        simulate(cfg)
    assert any("UNSTABLE" in str(w.message) for w in caught)


def test_run_data_carries_the_true_perturbation_and_the_stroke() -> None:
    cfg = _cfg()
    run = simulate(cfg)
    assert run.psi is not None and run.psi.shape == (len(run), 2)
    assert np.max(np.abs(run.psi[:, 0])) > 0.01  # the perturbation set acts
    ideal = simulate(_cfg(plant={"perturbation.enabled": False}))
    assert ideal.psi is not None and np.max(np.abs(ideal.psi)) == 0.0
    assert run.info["fine_stroke_m"] == cfg.plant.fine_stroke_m
    assert run.info["control_rate_hz"] == 5000.0
