"""Gains for a model, a control rate and a loop delay, with a stated robustness margin.

Rules (``dt = 1 / rate``, ``c = b1 b2 / (b1 + b2)``, ``tol`` the relative uncertainty of ``b``)::

    lambda_end = P     = min(bandwidth, lambda_max / margin)            [rad/s]
    lambda_1   = P_1   = lambda_end / 5                                 (the paper's ratio)
    q_cutoff_hz        = 0.6 lambda_end                                 (~3.8 x lambda_end / 2 pi)
    null motion: a double root of the coarse-error dynamics at w_n = lambda_end, i.e.
        kp = (w_n^2 - lambda_1 P_1) / c,   kd = (2 w_n - lambda_1 - P_1) / c

``lambda_max`` is the largest ``lambda_end = P`` (the other gains as above) for which the
discrete closed loop -- exact ZOH plant, the controller code, observer, velocity estimator and
``delay_periods`` periods of input delay -- is stable for every plant ``b_j (1 +- tol)`` (both
stages, all four corners, measured and estimated velocity, input delays 0, d/2 and d):
:func:`spectral_radius` = :func:`~.controller.check_stability` with ``delay_periods``. ``margin``
(default 2) is then a gain margin on the end-point bandwidth. The chosen gains are checked once
more at ``lambda_end`` itself; if that fails, ``q_cutoff_hz`` and then ``w_n`` are halved until it
holds. For the paper's model at 5 kHz this gives the paper's 500/100 rad/s, a 300 Hz observer
corner and ``kp = 2.78e4 1/m``, ``kd = 92.7 s/m`` (config/dualstage.yaml).

``delay_periods = d``: the command computed from the sample at ``t_k`` is applied over
``[t_{k+d}, t_{k+d+1})`` (0 in lockstep; about 1 for a realtime loop whose command arrives within
the period). The config written carries ``stability_delay_periods = d``, so the controller's own
start-up check covers the same delay.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .controller import ControllerConfig, check_stability
from .errors import ConfigurationError
from .model import DualStageModel
from .simulate import SimConfig

__all__ = ["TuneResult", "spectral_radius", "tune"]


def spectral_radius(
    nominal: DualStageModel,
    config: ControllerConfig,
    dt: float,
    *,
    tol: float = 0.0,
    delay_periods: int = 0,
) -> float:
    """Worst spectral radius of the closed loop over the plants ``b_j (1 +- tol)`` (and the
    nominal one), the velocity sources ``config`` can use and the input delays ``0, d/2, d``
    periods: :func:`~.controller.check_stability` with ``delay_periods = d``."""
    cfg = dataclasses.replace(config, stability_gain_tolerance=tol, on_unstable="ignore")
    rep = check_stability(
        nominal, cfg, dt, on_unstable="ignore", delay_periods=float(delay_periods)
    )
    return float(rep.spectral_radius)


@dataclass(frozen=True)
class TuneResult:
    """The tuned configuration and why: ``reasons`` are the lines written as comments."""

    config: SimConfig
    lambda_max: float  # largest stable lambda_end = P [rad/s] (robust, with the delay)
    spectral_radius: float  # worst radius of the chosen gains (robust, with the delay)
    tolerance: float  # relative b uncertainty checked
    margin: float
    delay_periods: int
    reasons: tuple[str, ...]


def _gains(base: ControllerConfig, nominal: DualStageModel, lam: float, wn_factor: float,
           q_factor: float) -> ControllerConfig:  # fmt: skip
    b1, b2 = nominal.coarse.b, nominal.fine.b
    c = b1 * b2 / (b1 + b2)
    lam1 = lam / 5.0
    wn = wn_factor * lam
    kp = max(0.0, (wn * wn - lam1 * lam1) / c)
    kd = max(0.0, (2.0 * wn - 2.0 * lam1) / c)
    return dataclasses.replace(
        base,
        lambda_end=lam,
        p_end=lam,
        lambda_coarse=lam1,
        p_coarse=lam1,
        observer=dataclasses.replace(base.observer, q_cutoff_hz=round(q_factor * 0.6 * lam, 6)),
        null_motion=dataclasses.replace(
            base.null_motion, kp=float(f"{kp:.4g}"), kd=float(f"{kd:.4g}")
        ),
    )


def tune(
    nominal: DualStageModel,
    control_rate_hz: float,
    *,
    delay_periods: int = 0,
    b_rel_uncertainty: float = 0.0,
    bandwidth_rad_s: float = 500.0,
    margin: float = 2.0,
    min_tolerance: float = 0.3,
    base: SimConfig | None = None,
) -> TuneResult:
    """Gains for ``nominal`` at ``control_rate_hz`` with ``delay_periods`` of input delay (see
    the module docstring); ``b_rel_uncertainty`` is the identified relative half-width of the b
    intervals (the check uses ``tol = max(min_tolerance, b_rel_uncertainty)``). The other
    settings come from ``base`` (default: the core defaults). Raises
    :class:`ConfigurationError` when no gain is stable at that rate and delay."""
    if not (math.isfinite(control_rate_hz) and 1.0 <= control_rate_hz <= 1e6):
        raise ConfigurationError(
            f"control_rate_hz = {control_rate_hz!r}: expected a finite value in [1, 1e6] [Hz]"
        )
    if not (isinstance(delay_periods, int) and 0 <= delay_periods <= 20):
        raise ConfigurationError(
            f"delay_periods = {delay_periods!r}: expected an integer in [0, 20] [periods]"
        )
    if not (math.isfinite(margin) and margin >= 1.0):
        raise ConfigurationError(f"margin = {margin!r}: expected a finite value >= 1")
    if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0.0):
        raise ConfigurationError(f"bandwidth_rad_s = {bandwidth_rad_s!r}: expected > 0 [rad/s]")
    if not (math.isfinite(b_rel_uncertainty) and 0.0 <= b_rel_uncertainty < 0.9):
        raise ConfigurationError(
            f"b_rel_uncertainty = {b_rel_uncertainty!r}: expected a value in [0, 0.9)"
        )
    base = SimConfig() if base is None else base
    dt = round(1e9 / control_rate_hz) * 1e-9
    tol = min(0.9, max(min_tolerance, b_rel_uncertainty))
    ctrl0 = dataclasses.replace(
        base.controller, stability_gain_tolerance=tol, stability_delay_periods=float(delay_periods)
    )

    def rho(lam: float, wn_f: float = 1.0, q_f: float = 1.0) -> float:
        cfg = _gains(ctrl0, nominal, lam, wn_f, q_f)
        return spectral_radius(nominal, cfg, dt, tol=tol, delay_periods=delay_periods)

    # largest stable lambda_end (bisection in log lambda over [1, 1e5] rad/s)
    lo, hi = 1.0, min(1.0e5, 2.0 / dt)
    if rho(lo) >= 1.0:
        raise ConfigurationError(
            f"no stable gains at {control_rate_hz:g} Hz with {delay_periods} period(s) of delay "
            f"and b +-{100 * tol:.0f} %: even lambda_end = 1 rad/s is unstable"
        )
    if rho(hi) < 1.0:
        lam_max = hi
    else:
        while hi / lo > 1.01:
            mid = math.sqrt(lo * hi)
            if rho(mid) < 1.0:
                lo = mid
            else:
                hi = mid
        lam_max = lo
    lam = min(bandwidth_rad_s, lam_max / margin)
    step = 10.0 ** (math.floor(math.log10(lam)) - 2)  # 3 significant digits, rounded down
    lam = round(math.floor(lam / step * (1.0 + 1e-12)) * step, 12)
    wn_f, q_f = 1.0, 1.0
    r = rho(lam, wn_f, q_f)
    notes: list[str] = []
    for _ in range(8):
        if r < 1.0:
            break
        if q_f > 0.13:
            q_f *= 0.5
            notes.append(f"observer corner halved to {q_f * 0.6 * lam:.4g} Hz (unstable above)")
        else:
            wn_f *= 0.5
            notes.append(f"null-motion root halved to {wn_f * lam:.4g} rad/s (unstable above)")
        r = rho(lam, wn_f, q_f)
    if r >= 1.0:
        raise ConfigurationError(
            f"no stable observer/null-motion gains at lambda_end = {lam:g} rad/s, "
            f"{control_rate_hz:g} Hz, delay {delay_periods}: spectral radius {r:.4f}"
        )
    ctrl = _gains(ctrl0, nominal, lam, wn_f, q_f)
    cfg = dataclasses.replace(
        base, control_rate_hz=float(control_rate_hz), nominal=nominal, controller=ctrl
    )
    b1, b2 = nominal.coarse.b, nominal.fine.b
    c = b1 * b2 / (b1 + b2)
    nm = ctrl.null_motion
    limited = "the bandwidth asked for" if lam >= bandwidth_rad_s else f"lambda_max / {margin:g}"
    reasons = (
        f"tuned by `dualstage tune` for {control_rate_hz:g} Hz (dt = {dt:.6g} s), input delay "
        f"{delay_periods} period(s), model coarse a = {nominal.coarse.a:.4g} 1/s, "
        f"b = {b1:.4g} m/s^2; fine a = {nominal.fine.a:.4g} 1/s, b = {b2:.4g} m/s^2",
        f"robustness: stability checked at b_j x (1 +- {tol:.3g}) (both stages, all corners, "
        "measured and estimated velocity, with the delay); largest stable lambda_end = P there: "
        f"lambda_max = {lam_max:.4g} rad/s",
        f"lambda_end = p_end = {lam:g} rad/s = min({bandwidth_rad_s:g} asked, lambda_max / "
        f"margin {margin:g} = {lam_max / margin:.4g}): set by {limited}; "
        f"lambda_end*dt = {lam * dt:.3g} rad/sample",
        f"lambda_coarse = p_coarse = lambda_end / 5 = {ctrl.lambda_coarse:g} rad/s "
        "(the paper's ratio)",
        f"observer.q_cutoff_hz = {ctrl.observer.q_cutoff_hz:.4g} Hz "
        f"({'0.6 lambda_end' if q_f == 1.0 else 'reduced'}: Q corner ~4x the end-point "
        "bandwidth, follows 10-15 Hz disturbances)",
        f"null motion: double root of the coarse-error dynamics at {wn_f * lam:.4g} rad/s "
        f"(c = b1 b2/(b1+b2) = {c:.4g} m/s^2): kp = (w^2 - lambda1 P1)/c = {nm.kp:.4g} 1/m, "
        f"kd = (2 w - lambda1 - P1)/c = {nm.kd:.4g} s/m",
        f"worst spectral radius of these gains (b +-{100 * tol:.0f} %, delay "
        f"{delay_periods}): {r:.4f}",
        *notes,
    )
    return TuneResult(cfg, lam_max, r, tol, margin, delay_periods, reasons)
