"""core.identify + core.excitation + core.tune on offline-simulated data (no ROS).

The true plant (issue 11) differs from the nominal model the experiment uses: coarse a = 3.0 1/s,
b = 8.744 m/s^2, fine a = 2.0 1/s, b = 49.16 m/s^2, with the package's perturbation set on
(Coulomb + viscous friction, step and sine disturbances) and a 10 nm encoder. The viscous
friction k_v = 0.05 s/m (normalized input per m/s) is indistinguishable from the damping, so the
identifiable pole is ``a + b k_v`` (3.437 and 4.458 1/s): that is the truth the intervals must
contain (and it is 14.6 % from the coarse 3.0).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.errors import ConfigurationError, InputError
from dualstage_ros.core.excitation import (
    ExcitationConfig,
    LoopModel,
    StageExcitation,
    simulate_excitation,
    simulate_excitation_record,
)
from dualstage_ros.core.identify import (
    DualStageFit,
    ExcitationError,
    fit_stage,
    identify,
    identify_run,
    t_quantile_975,
)
from dualstage_ros.core.metrics import compute_metrics
from dualstage_ros.core.model import DualStageModel, StageModel
from dualstage_ros.core.perturbation import FrictionConfig, StagePerturbationConfig
from dualstage_ros.core.plant import DualStagePlant, EncoderConfig, PlantConfig
from dualstage_ros.core.simulate import simulate
from dualstage_ros.core.timing import reconstruct_applied
from dualstage_ros.core.tune import _gains, spectral_radius, tune

TRUE = DualStageModel(StageModel(3.0, 8.744), StageModel(2.0, 49.16))
KV = 0.05  # viscous friction of the perturbation set (both stages)
FRICTION = {"coarse": 0.03, "fine": 0.02}  # Coulomb levels of the perturbation set
PLANT = PlantConfig(coarse=TRUE.coarse, fine=TRUE.fine, encoder=EncoderConfig(resolution_m=1e-8))
RATE = 5000.0
SEEDS = (1, 2, 3)


def _a_eff(stage: StageModel) -> float:
    return stage.a + stage.b * KV


def _windows(exc: ExcitationConfig) -> dict[str, tuple[float, float]]:
    c = exc.settle_s
    return {"coarse": (c, c + exc.coarse_s), "fine": (2 * c + exc.coarse_s, exc.duration_s)}


def _identify(seed: int, delay: int = 0, max_delay: int = 0) -> DualStageFit:
    exc = ExcitationConfig(seed=seed, horizon_periods=1)
    run = simulate_excitation(PLANT, DualStageModel(), exc, RATE, delay_periods=delay)
    return identify_run(run, windows=_windows(exc), max_delay=max_delay)


@pytest.fixture(scope="module")
def fits() -> dict[int, DualStageFit]:
    return {seed: _identify(seed) for seed in SEEDS}


def test_recovers_the_true_plant_within_the_targets(fits: dict[int, DualStageFit]) -> None:
    for fit in fits.values():
        for f, st in ((fit.coarse, TRUE.coarse), (fit.fine, TRUE.fine)):
            assert abs(f.b / st.b - 1.0) < 0.05, (f.stage, f.b)  # target: b within 5 %
            assert abs(f.coulomb - FRICTION[f.stage]) < 0.005
        assert abs(fit.coarse.a / _a_eff(TRUE.coarse) - 1.0) < 0.02
        assert abs(fit.coarse.a / TRUE.coarse.a - 1.0) < 0.15  # issue target (14.6 % is k_v)
        assert fit.coarse.offset == pytest.approx(0.04, abs=0.002)  # the step disturbance
        assert fit.coarse.disturbance_hz[0] == pytest.approx(15.0, abs=0.05)  # the sine


def test_every_95_interval_contains_the_truth_over_seeds(fits: dict[int, DualStageFit]) -> None:
    for seed, fit in fits.items():
        for f, st in ((fit.coarse, TRUE.coarse), (fit.fine, TRUE.fine)):
            truth = {"a": _a_eff(st), "b": st.b, "coulomb": FRICTION[f.stage]}
            for name, value in truth.items():
                lo, hi = getattr(f, f"{name}_ci95")
                assert lo <= value <= hi, (seed, f.stage, name, lo, value, hi)


def test_the_fine_pole_is_pinned_and_its_interval_holds_the_truth(
    fits: dict[int, DualStageFit],
) -> None:
    # within +-150 um the damping term a v is ~1 % of b u; with both unknowns of every friction
    # event fitted and the model's own velocity for the signs it is pinned to ~1 %
    for fit in fits.values():
        lo, hi = fit.fine.a_ci95
        assert lo <= _a_eff(TRUE.fine) <= hi
        assert hi - lo < 0.1 * _a_eff(TRUE.fine)
        assert fit.fine.b_rel_ci < 0.002
        c_lo, c_hi = fit.coarse.a_ci95
        assert c_hi - c_lo < 0.01 * _a_eff(TRUE.coarse)


def _lockstep_record(
    plant_config: PlantConfig, exc: ExcitationConfig, rate: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The lockstep experiment with the plant's true velocities: t, y2, v2, u2."""
    dt = 1.0 / rate
    plant = DualStagePlant(plant_config, dt)
    law = StageExcitation(DualStageModel(), exc, dt)
    rows = []
    for k in range(round(exc.duration_s * rate) + 1):
        m = plant.measure()
        u1, u2 = law.plan(k * dt, m.y1, m.y2, m.v1, m.v2, 1)[:2]
        rows.append((k * dt, m.y2, m.v2, u2))
        plant.step(u1, u2)
    tab = np.array(rows)
    return tab[:, 0], tab[:, 1], tab[:, 2], tab[:, 3]


def test_friction_switching_inside_a_period_is_not_read_as_damping() -> None:
    # Coulomb friction alone and the true velocities, at 1 kHz: the one model error left is
    # where inside the period of a reversal the friction switches. Its force's integral and
    # first moment there are both unknown (an input impulse and a position step per event);
    # with the integral alone the fine pole came out 2.80 [2.61, 2.99] vs 4.458 1/s
    fine = StagePerturbationConfig(friction=FrictionConfig(coulomb=0.02, viscous=KV))
    pert = dataclasses.replace(PLANT.perturbation, fine=fine)
    plant = dataclasses.replace(PLANT, perturbation=pert, encoder=EncoderConfig())
    exc = ExcitationConfig(seed=1, fine_bandwidth_rad_s=200.0, horizon_periods=1)
    t, y, v, u = _lockstep_record(plant, exc, 1000.0)
    lo, hi = _windows(exc)["fine"]
    sel = (t >= lo) & (t < hi)
    f = fit_stage("fine", y[sel], u[sel], 1e-3, v=v[sel], segment_s=0.05, harmonics=0)
    np.testing.assert_allclose([f.a, f.b, f.coulomb], [_a_eff(TRUE.fine), 49.16, 0.02], rtol=1e-3)
    assert f.residual_rms_m < 1e-10  # no measurement noise: what is left is the model's


def test_the_pole_interval_widens_with_the_position_quantum_and_holds_the_truth() -> None:
    # what a coarser encoder costs: the fine pole's interval at 1 kHz with 10 nm and 100 nm
    widths = {}
    for res in (1e-8, 1e-7):
        plant = dataclasses.replace(PLANT, encoder=EncoderConfig(resolution_m=res))
        for seed in (1, 2):  # both signs of the doublets
            exc = ExcitationConfig(seed=seed, fine_bandwidth_rad_s=200.0, horizon_periods=1)
            run = simulate_excitation(plant, DualStageModel(), exc, 1000.0)
            f = identify_run(run, windows=_windows(exc), max_delay=0).fine
            lo, hi = f.a_ci95
            assert lo <= _a_eff(TRUE.fine) <= hi, (res, seed, lo, hi)
            assert f.b_ci95[0] <= TRUE.fine.b <= f.b_ci95[1], (res, seed, f.b_ci95)
            widths.setdefault(res, []).append(hi - lo)
    assert min(widths[1e-7]) > 3.0 * max(widths[1e-8])


# 1 kHz: what the realtime layout holds (core.layouts). The doublets' steps are 6 periods there,
# so a stop-and-go at an input step (the next doublet of the other sign) would be a reversal pair
# within a period or two that the positions cannot place. One sign for all the doublets of an
# experiment removes those stops. The fine stage's 10 Hz disturbance is below the 50 ms
# segments' rate: found by the RSS scan (a spectrum of the residual sees only its ~30 Hz leak).
def _loop_1khz(seed: int) -> LoopModel:
    return LoopModel(jitter_periods=1, late_tick_probability=0.05, late_tick_periods=3, seed=seed)


@pytest.fixture(scope="module")
def fits_1khz() -> dict[tuple[str, int], DualStageFit]:
    out = {}
    for seed in SEEDS:  # both signs of the doublets
        kw = {"seed": seed, "fine_bandwidth_rad_s": 200.0}  # identify --run's at 1 kHz
        exc = ExcitationConfig(horizon_periods=1, **kw)  # type: ignore[arg-type]
        run = simulate_excitation(PLANT, DualStageModel(), exc, 1000.0)
        out[("lockstep", seed)] = identify_run(run, windows=_windows(exc), max_delay=0)
        exc = ExcitationConfig(horizon_periods=10, **kw)  # type: ignore[arg-type]
        run, applied, _plans = simulate_excitation_record(
            PLANT, DualStageModel(), exc, 1000.0, loop=_loop_1khz(seed)
        )
        out[("realtime", seed)] = identify_run(run, windows=_windows(exc), applied=applied)
    return out


def test_at_1khz_the_fine_intervals_contain_the_truth(
    fits_1khz: dict[tuple[str, int], DualStageFit],
) -> None:
    for key, fit in fits_1khz.items():
        f = fit.fine
        assert abs(f.b / TRUE.fine.b - 1.0) < 0.05, (key, f.b)
        truth = {"a": _a_eff(TRUE.fine), "b": TRUE.fine.b, "coulomb": FRICTION["fine"]}
        for name, value in truth.items():
            lo, hi = getattr(f, f"{name}_ci95")
            assert lo <= value <= hi, (key, name, lo, value, hi)
        lo, hi = f.a_ci95
        # pinned (widths 0.04-1.6 1/s over 30 loop seeds): an interval that holds the truth
        # only by being wide fails here
        assert hi - lo < 0.5 * _a_eff(TRUE.fine), (key, lo, hi)
        assert f.disturbance_hz and f.disturbance_hz[0] == pytest.approx(10.0, abs=0.01), key
        c = fit.coarse
        assert abs(c.b / TRUE.coarse.b - 1.0) < 0.05 and abs(c.a / TRUE.coarse.a - 1.0) < 0.15
        assert c.a_ci95[0] <= _a_eff(TRUE.coarse) <= c.a_ci95[1], key
        assert c.b_ci95[0] <= TRUE.coarse.b <= c.b_ci95[1], key


def test_the_fine_input_never_flips_where_the_stage_is_at_rest() -> None:
    for rate in (RATE, 1000.0):
        for seed in SEEDS:
            exc = StageExcitation(DualStageModel(), ExcitationConfig(seed=seed), 1.0 / rate)
            ff, vff = np.array(exc._ff), np.array(exc._vff)
            flips = np.flatnonzero(ff[:-1] * ff[1:] < 0.0) + 1
            assert flips.size > 20
            # a flip only at a velocity peak (+A -> -A, -A -> +A inside a doublet), never at rest
            assert np.min(np.abs(vff[flips])) > 0.3 * np.max(np.abs(vff)), (rate, seed)


def test_measures_a_one_period_delay() -> None:
    # from the commands alone (a bag without the applied input): the residual's minimum
    fit = _identify(4, delay=1, max_delay=2)
    assert fit.delay_periods == 1
    assert fit.delay_s == pytest.approx(1.0 / RATE)
    assert fit.residual_by_delay[1] < 0.5 * fit.residual_by_delay[0]
    assert abs(fit.coarse.b / TRUE.coarse.b - 1.0) < 0.05


# a realtime loop (what `dualstage identify --run --mode realtime` meets): ~1 ms from a sample to
# its command at 5 kHz, jitter, and late ticks that integrate several periods without a sample
def _loop(seed: int) -> LoopModel:
    return LoopModel(
        latency_periods=5, jitter_periods=3, late_tick_probability=0.1, late_tick_periods=4,
        seed=seed,
    )  # fmt: skip


@pytest.fixture(scope="module")
def realtime() -> dict[int, tuple[object, object, DualStageFit]]:
    out = {}
    for seed in SEEDS[:2]:
        exc = ExcitationConfig(seed=seed, horizon_periods=50)
        run, applied, plans = simulate_excitation_record(
            PLANT, DualStageModel(), exc, RATE, loop=_loop(seed)
        )
        fit = identify_run(run, windows=_windows(exc), applied=applied)
        out[seed] = ((run, applied, plans), exc, fit)
    return out


def test_realtime_record_with_late_ticks_is_fitted_on_the_applied_input(
    realtime: dict[int, tuple[object, object, DualStageFit]],
) -> None:
    for seed, (rec, exc, fit) in realtime.items():
        run = rec[0]  # type: ignore[index]
        assert isinstance(exc, ExcitationConfig)
        periods = round(exc.duration_s * RATE) + 1
        assert run.t.size < 0.8 * periods  # a quarter of the periods have no sample
        for f, st in ((fit.coarse, TRUE.coarse), (fit.fine, TRUE.fine)):
            assert abs(f.b / st.b - 1.0) < 0.05, (seed, f.stage, f.b)
            truth = {"a": _a_eff(st), "b": st.b, "coulomb": FRICTION[f.stage]}
            for name, value in truth.items():
                lo, hi = getattr(f, f"{name}_ci95")
                assert lo <= value <= hi, (seed, f.stage, name, lo, value, hi)
        assert abs(fit.coarse.a / TRUE.coarse.a - 1.0) < 0.15
        assert fit.coarse.b_rel_ci < 0.01 and fit.fine.b_rel_ci < 0.02
        # the delay measured per period: 5 + 0..3 periods, + up to 3 inside a late tick
        assert 5 <= fit.delay_periods <= 8
        assert fit.delay_stats["max"] <= 5 + 3 + 3
        assert fit.delay_stats["periods_known_fraction"] == 1.0


def test_reconstructs_the_applied_input_of_every_period_from_the_record(
    realtime: dict[int, tuple[object, object, DualStageFit]],
) -> None:
    # what the bag holds: each sample's reported input (of the period before it) and the
    # commands; the horizon rule gives back every period's input, late ticks included
    (run, applied, plans), _exc, _fit = realtime[SEEDS[0]]  # type: ignore[misc]
    ks = np.rint(run.t * RATE).astype(np.int64)
    reported = np.full((ks.size, 2), np.nan)
    reported[1:] = applied.u[ks[1:] - 1]
    got = reconstruct_applied(ks, reported, plans, 1.0 / RATE)
    m0, m1 = int(ks[0]), int(ks[-1])
    np.testing.assert_array_equal(got.u, applied.u[m0:m1])
    # the delay too, but where several commands planned the same input (zero: before the
    # first command and after the experiment) the newest is taken
    live = np.any(applied.u[m0:m1] != 0.0, axis=1)
    assert np.mean(live) > 0.99
    np.testing.assert_array_equal(got.delay[live], applied.delay[m0:m1][live])
    np.testing.assert_allclose(got.t, applied.t[m0:m1], atol=1e-12)
    # a stage that applied something else (a safe stop) for a late tick: only the period it
    # reports is known, the others of that tick are not
    gaps = np.flatnonzero(np.diff(ks) > 1)
    gap = int(gaps[gaps.size // 2]) + 1
    bad = reported.copy()
    bad[gap] = (0.0123, -0.0456)
    got = reconstruct_applied(ks, bad, plans, 1.0 / RATE)
    k_prev, k_cur = int(ks[gap - 1]), int(ks[gap])
    assert np.all(np.isnan(got.u[k_prev - m0 : k_cur - 1 - m0]))
    assert np.all(got.delay[k_prev - m0 : k_cur - m0] == -1)
    np.testing.assert_array_equal(got.u[k_cur - 1 - m0], (0.0123, -0.0456))
    assert np.sum(~got.known) == k_cur - 1 - k_prev


def test_lost_samples_without_the_applied_input_are_refused() -> None:
    exc = ExcitationConfig(seed=1, coarse_s=0.4, fine_s=0.2)
    run = simulate_excitation(PLANT, DualStageModel(), exc, RATE, loop=_loop(1))
    with pytest.raises(InputError, match="sampling gaps"):
        identify_run(run, windows=_windows(exc))


def test_ideal_plant_is_recovered_exactly() -> None:
    plant = dataclasses.replace(
        PLANT,
        perturbation=dataclasses.replace(PLANT.perturbation, enabled=False),
        encoder=EncoderConfig(),
    )
    exc = ExcitationConfig(seed=5, coarse_s=0.8, fine_s=0.3)
    run = simulate_excitation(plant, DualStageModel(), exc, RATE)
    c = exc.settle_s
    sel = (run.t >= c) & (run.t < c + exc.coarse_s)
    f = fit_stage("coarse", run.y1[sel], run.u[sel, 0], 1.0 / RATE, segment_s=0.1)
    # exact but for the friction-event impulses fitted at the velocity reversals
    np.testing.assert_allclose([f.a, f.b], [3.0, 8.744], rtol=1e-3)
    assert f.residual_rms_m < 1e-9


def test_refuses_records_that_do_not_excite() -> None:
    n = 5000
    t = np.arange(n) / RATE
    still = np.zeros(n)
    with pytest.raises(ExcitationError, match="coarse stage: the input is constant"):
        identify(t, still, still, np.zeros((n, 2)), coarse_segment_s=0.1)
    # the 5 mm move of the package: 0.15 s of one bang-bang move is too little to pin b
    run = simulate(load_sim_config())
    with pytest.raises(ExcitationError, match="coarse stage: "):
        identify_run(run, max_delay=0)
    with pytest.raises(ExcitationError, match="samples"):
        identify(t[:100], still[:100], still[:100], np.ones((100, 2)))


def test_t_quantiles() -> None:
    assert t_quantile_975(1) == pytest.approx(12.706)
    assert t_quantile_975(10) == pytest.approx(2.228)
    assert t_quantile_975(100) == pytest.approx(1.984, abs=1e-3)
    assert t_quantile_975(100000) == pytest.approx(1.95996, abs=1e-4)


def test_excitation_is_bounded_and_aborts_outside_its_window() -> None:
    exc = ExcitationConfig()
    run = simulate_excitation(PLANT, DualStageModel(), exc, RATE)
    assert np.max(np.abs(run.u)) <= exc.u_max
    assert np.max(np.abs(run.y1)) <= exc.window_factor * exc.coarse_amplitude_m
    assert np.max(np.abs(run.y2)) <= exc.window_factor * exc.fine_amplitude_m
    law = StageExcitation(DualStageModel(), exc, 1.0 / RATE)
    law.step(0.0, 0.0, 0.0)
    assert law.step(1e-3, 1.0, 0.0) == (0.0, 0.0)  # 1 m off: aborted, zero, latched
    assert "coarse stage left its window" in law.reason
    assert law.step(2e-3, 0.0, 0.0) == (0.0, 0.0)


def test_realtime_experiment_arms_before_it_starts() -> None:
    dt = 1.0 / RATE
    exc = ExcitationConfig(arm_s=0.01, arm_max_gap_periods=2, arm_timeout_s=0.05)
    law = StageExcitation(DualStageModel(), exc, dt)
    law.step(0.0, 0.0, 0.0)
    # a late tick (5 periods) with the fine stage outside its window: held, no abort, not started
    law.step(5 * dt, 0.0, 0.9 * exc.fine_stroke_m)
    assert law.status.value == "running" and law.started_at is None
    k = 6
    while law.started_at is None:  # on time and within the windows for arm_s: it starts
        law.step(k * dt, 0.0, 0.0)
        k += 1
    assert law.started_at == pytest.approx((5 + round(0.01 * RATE)) * dt)
    assert law.elapsed(law.started_at + 0.1) == pytest.approx(0.1)
    law.step(k * dt, 0.0, 0.9 * exc.fine_stroke_m)  # started: the window aborts
    assert law.status.value == "aborted" and "fine stage left its window" in law.reason
    # a loop that never gets on time is refused after arm_timeout_s
    law = StageExcitation(DualStageModel(), exc, dt)
    k = 0
    while law.status.value == "running":
        law.step(k * dt, 0.0, 0.0)
        k += 3
    assert "did not sample on time" in law.reason and k * dt > exc.arm_timeout_s


def test_the_horizon_plans_the_doublets_on_the_nominal_rollout() -> None:
    # with the nominal plant itself (no perturbation, exact encoder) the rollout is the future:
    # the pairs a command plans are the inputs the next samples compute
    nominal = DualStageModel()
    plant = PlantConfig(
        coarse=nominal.coarse,
        fine=nominal.fine,
        perturbation=dataclasses.replace(PLANT.perturbation, enabled=False),
    )
    exc = ExcitationConfig(seed=3, horizon_periods=60, coarse_s=0.2, fine_s=0.1)
    _run, applied, plans = simulate_excitation_record(plant, nominal, exc, RATE)
    k0 = round((2 * exc.settle_s + exc.coarse_s + 0.02) * RATE)  # inside the fine phase
    planned = np.array(plans[k0]).reshape(-1, 2)
    got = applied.u[k0 : k0 + 60]
    err = np.max(np.abs(planned - got), axis=0)
    assert err[1] < 1e-12  # the fine stage: doublets and hold, exactly
    # (not the coarse hold: its integrator's part is held over the horizon, standing for a
    # disturbance this plant does not have, so its prediction drifts by design)
    assert np.ptp(planned[:, 1]) > 0.2  # the doublets are in it


# ----------------------------------------------------------------------------- tune


def test_tune_gives_the_papers_gains_at_5khz_and_respects_the_delay() -> None:
    res = tune(DualStageModel(), 5000.0)
    c = res.config.controller
    assert (c.lambda_end, c.p_end, c.lambda_coarse, c.p_coarse) == (500.0, 500.0, 100.0, 100.0)
    assert c.observer.q_cutoff_hz == pytest.approx(300.0)
    cc = 10.93 * 40.97 / (10.93 + 40.97)
    assert c.null_motion.kp == pytest.approx((500.0**2 - 100.0**2) / cc, rel=1e-3)
    assert c.null_motion.kd == pytest.approx((1000.0 - 200.0) / cc, rel=1e-3)
    assert res.spectral_radius < 1.0 and res.lambda_max > 2 * 500.0
    delayed = tune(DualStageModel(), 5000.0, delay_periods=1)
    assert delayed.lambda_max < res.lambda_max
    lam = delayed.config.controller.lambda_end
    assert lam <= delayed.lambda_max / 2.0
    # the margin is real: the same rules at 1.1 x lambda_max are unstable with the delay
    beyond = _gains(delayed.config.controller, DualStageModel(), 1.1 * delayed.lambda_max, 1, 1)
    assert spectral_radius(DualStageModel(), beyond, 2e-4, tol=0.3, delay_periods=1) >= 1.0
    with pytest.raises(ConfigurationError, match="delay_periods"):
        tune(DualStageModel(), 5000.0, delay_periods=-1)


def test_package_config_meets_the_papers_fig6_claim() -> None:
    from dualstage_ros.config import package_yaml
    from dualstage_ros.paper import paper_cases

    assert (
        package_yaml()
        == (
            __import__("pathlib").Path(__file__).resolve().parents[1] / "config" / "dualstage.yaml"
        ).read_text()
    )
    cases = paper_cases(load_sim_config())
    nm = compute_metrics(simulate(cases["move_po_null"])).to_dict()
    po = compute_metrics(simulate(cases["move_po"])).to_dict()
    assert nm["max_abs_fine_m"] <= 0.3 * po["max_abs_fine_m"]
    assert nm["max_abs_error_m"] <= 1.1 * po["max_abs_error_m"]
    assert nm["rms_error_m"] <= 1.2 * po["rms_error_m"]


def test_tuned_from_identified_tracks_like_tuned_from_truth(fits: dict[int, DualStageFit]) -> None:
    fit = fits[SEEDS[0]]
    rel = max(fit.coarse.b_rel_ci, fit.fine.b_rel_ci)
    plant = dataclasses.replace(PLANT, encoder=EncoderConfig())
    errs = {}
    for name, model, u in (("identified", fit.model(), rel), ("truth", TRUE, 0.0)):
        cfg = tune(model, RATE, b_rel_uncertainty=u).config
        m = compute_metrics(simulate(dataclasses.replace(cfg, plant=plant))).to_dict()
        errs[name] = (m["max_abs_error_m"], m["rms_error_m"])
    assert errs["identified"][0] <= 1.2 * errs["truth"][0], errs
    assert errs["identified"][1] <= 1.2 * errs["truth"][1], errs
