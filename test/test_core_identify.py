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
from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.excitation import ExcitationConfig, StageExcitation, simulate_excitation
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
from dualstage_ros.core.plant import EncoderConfig, PlantConfig
from dualstage_ros.core.simulate import simulate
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
    exc = ExcitationConfig(seed=seed)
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


def test_the_fine_pole_interval_says_it_is_not_pinned(fits: dict[int, DualStageFit]) -> None:
    # within +-150 um the damping term a v is ~1 % of b u: the interval is wide, honestly
    for fit in fits.values():
        lo, hi = fit.fine.a_ci95
        assert hi - lo > 0.5 * _a_eff(TRUE.fine)
        assert fit.fine.b_rel_ci < 0.02  # while b is pinned
        c_lo, c_hi = fit.coarse.a_ci95
        assert c_hi - c_lo < 0.2 * _a_eff(TRUE.coarse)  # the coarse pole is


def test_measures_a_one_period_delay() -> None:
    fit = _identify(4, delay=1, max_delay=2)
    assert fit.delay_periods == 1
    assert fit.delay_s == pytest.approx(1.0 / RATE)
    assert fit.residual_by_delay[1] < 0.5 * fit.residual_by_delay[0]
    assert abs(fit.coarse.b / TRUE.coarse.b - 1.0) < 0.05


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
