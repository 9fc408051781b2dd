"""``dualstage simulate --paper DIR``: the paper's simulations (Figs 3-6) and a metrics table.

Cases (all from the loaded configuration, only the named switches changed):

- Fig 3, step response: a small end-point step (``STEP_M``, inside the fine stroke, no input
  saturation) on the ideal plant, coarse-only baseline against the dual stage (PCSMC with
  observer and null motion). The dual stage responds with the end-point bandwidth
  ``lambda = 500`` rad/s, the coarse-only loop with ``lambda_1 = 100`` rad/s.
- Fig 4, the perturbation inputs ``psi_1, psi_2`` (normalized) acting during the 5 mm move:
  friction and external input disturbances of the plant's perturbation set, with the observer
  estimate.
- Fig 5, the 5 mm time-optimal move under the perturbation set, null motion off, with and
  without the perturbation observer (PO): end-point error, fine stroke, inputs.
- Fig 6, PO and null motion together against PO alone: the fine stage is held near neutral while
  the end-point error and the inputs are almost unchanged.

``metrics.md`` tabulates :class:`~dualstage_ros.core.metrics.Metrics` of every case.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from .core.metrics import RunData, compute_metrics
from .core.simulate import SimConfig, simulate
from .core.spec import replace_flat
from .plots import overlay, psi_hat, save

__all__ = ["STEP_M", "paper_cases", "write_paper"]

#: end-point step of Fig 3 [m]
STEP_M = 20e-6
#: simulated time of the step response [s]
STEP_DURATION_S = 0.08


def _with(
    cfg: SimConfig,
    controller: dict[str, Any] | None = None,
    plant: dict[str, Any] | None = None,
    **top: Any,
) -> SimConfig:
    ctrl = replace_flat(cfg.controller, controller) if controller else cfg.controller
    pl = replace_flat(cfg.plant, plant) if plant else cfg.plant
    return dataclasses.replace(cfg, controller=ctrl, plant=pl, **top)


def paper_cases(base: SimConfig) -> dict[str, SimConfig]:
    """The configurations of the paper's simulations, by case name."""
    start = base.trajectory.start_position_m
    step_traj = replace_flat(base.trajectory, {"targets_m": [start + STEP_M]})
    step = dataclasses.replace(
        base, trajectory=step_traj, reference="step", duration_s=STEP_DURATION_S
    )
    ideal = {"perturbation.enabled": False}
    pert = {"perturbation.enabled": True}
    return {
        "step_coarse_only": _with(step, {"mode": "coarse_only"}, ideal),
        "step_dual": _with(
            step, {"mode": "dual", "observer.enabled": True, "null_motion.enabled": True}, ideal
        ),
        "move_no_po": _with(
            base, {"mode": "dual", "observer.enabled": False, "null_motion.enabled": False}, pert
        ),
        "move_po": _with(
            base, {"mode": "dual", "observer.enabled": True, "null_motion.enabled": False}, pert
        ),
        "move_po_null": _with(
            base, {"mode": "dual", "observer.enabled": True, "null_motion.enabled": True}, pert
        ),
    }


CASE_TITLES = {
    "step_coarse_only": "Fig 3: step, coarse only",
    "step_dual": "Fig 3: step, dual stage (PCSMC)",
    "move_no_po": "Fig 5: 5 mm move, without PO",
    "move_po": "Fig 5: 5 mm move, with PO",
    "move_po_null": "Fig 6: 5 mm move, PO + null motion",
}


def _panel(ax: Any, ylabel: str) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def _fig3(runs: dict[str, RunData], out: Path) -> Path:
    co, du = runs["step_coarse_only"], runs["step_dual"]
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.4), sharex=True, layout="constrained")
    fig.suptitle(f"Fig 3: step response ({STEP_M * 1e6:g} µm end-point step, ideal plant)")
    ax = axes[0]
    start = co.yr[0] - STEP_M
    ax.plot(du.t * 1e3, (du.yr - start) * 1e6, "k--", lw=1.0, label="reference step")
    overlay(
        [("coarse only: end point", co), ("dual stage: end point", du)],
        "y",
        ax,
        1e6,
        [{"color": "tab:orange"}, {"color": "tab:blue"}],
    )
    for line in ax.lines[1:]:
        line.set_ydata(line.get_ydata() - start * 1e6)
    ax.plot(
        du.t * 1e3,
        (du.y1 - start) * 1e6,
        color="tab:blue",
        ls=":",
        lw=1.0,
        label="dual stage: coarse $y_1$",
    )
    _panel(ax, "position from start [µm]")
    ax = axes[1]
    overlay([("dual stage: fine $y_2$", du)], "y2", ax, 1e6, [{"color": "tab:green"}])
    _panel(ax, "fine stroke $y_2$ [µm]")
    axes[-1].set_xlabel("time [ms]")
    return save(fig, out / "fig3_step_response.png")


def _fig4(runs: dict[str, RunData], out: Path) -> Path:
    run = runs["move_po"]
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.6), sharex=True, layout="constrained")
    fig.suptitle(
        "Fig 4: normalized perturbation inputs ψ_j (friction + external disturbance)"
        "\nduring the 5 mm move, and the observer estimate"
    )
    est = psi_hat(run)
    for j, ax in enumerate(axes):
        assert run.psi is not None
        ax.plot(
            run.t * 1e3, run.psi[:, j], color="black", lw=1.2, label=f"true $\\psi_{j + 1}$ (plant)"
        )
        if est is not None:
            ax.plot(
                run.t * 1e3,
                est[j],
                color="tab:green",
                ls="--",
                lw=1.0,
                label=f"observer $\\hat\\Psi_{j + 1}$",
            )
        _panel(ax, f"{('coarse', 'fine')[j]} stage ψ{j + 1} [normalized]")
    axes[-1].set_xlabel("time [ms]")
    return save(fig, out / "fig4_perturbations.png")


def _move_figure(a: tuple[str, RunData], b: tuple[str, RunData], title: str, path: Path) -> Path:
    fig, axes = plt.subplots(4, 1, figsize=(8.0, 10.0), sharex=True, layout="constrained")
    fig.suptitle(title)
    styles = [{"color": "tab:red", "alpha": 0.85}, {"color": "tab:blue"}]
    ax = axes[0]
    ax.plot(b[1].t * 1e3, b[1].yr * 1e3, "k--", lw=1.0, label="reference $y_r$")
    overlay([(f"{a[0]}: end point y", a[1]), (f"{b[0]}: end point y", b[1])], "y", ax, 1e3, styles)
    _panel(ax, "position [mm]")

    def peak(run: RunData, values: Any) -> str:
        return f"max |.| {float(np.max(np.abs(values))) * 1e6:.2f} µm"

    overlay([(f"{lab}: {peak(r, r.error)}", r) for lab, r in (a, b)], "error", axes[1], 1e6, styles)
    _panel(axes[1], "error $e = y - y_r$ [µm]")
    overlay([(f"{lab}: {peak(r, r.y2)}", r) for lab, r in (a, b)], "y2", axes[2], 1e6, styles)
    _panel(axes[2], "fine stroke $y_2$ [µm]")
    ax = axes[3]
    for (label, run), st in zip((a, b), styles, strict=True):
        ax.plot(run.t * 1e3, run.u[:, 0], lw=1.0, ls="-", label=f"{label}: $u_1$", **st)
        ax.plot(run.t * 1e3, run.u[:, 1], lw=1.0, ls=":", label=f"{label}: $u_2$", **st)
    ax.set_ylim(-1.1, 1.1)
    _panel(ax, "normalized input u [-]")
    axes[-1].set_xlabel("time [ms]")
    tf = b[1].info.get("t_final_s")
    if tf:
        for ax in axes:
            ax.axvline(tf * 1e3, color="gray", ls=":", lw=0.8)
    return save(fig, path)


def _table(metrics: dict[str, dict[str, Any]]) -> str:
    cols = [
        ("move_time_s", "move [ms]", 1e3),
        ("settle_time_s", "settle [ms]", 1e3),
        ("max_abs_error_during_m", "max abs e during [µm]", 1e6),
        ("max_abs_error_after_m", "max abs e after [µm]", 1e6),
        ("rms_error_m", "RMS e [µm]", 1e6),
        ("final_abs_error_m", "final abs e [µm]", 1e6),
        ("max_abs_fine_m", "max abs y2 [µm]", 1e6),
        ("saturation_fraction", "saturated [%]", 100.0),
        ("control_effort", "effort [s]", 1.0),
    ]
    head = "| case | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|---|" + "---:|" * len(cols)
    lines = [head, sep]
    for name, m in metrics.items():
        cells = []
        for key, _, scale in cols:
            v = m.get(key)
            cells.append("not settled" if v is None else f"{float(v) * scale:.4g}")
        lines.append(f"| {CASE_TITLES.get(name, name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_paper(base: SimConfig, out_dir: Path) -> list[Path]:
    """Simulate every case of :func:`paper_cases` and write Figs 3-6 and ``metrics.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = paper_cases(base)
    runs = {name: simulate(cfg) for name, cfg in cases.items()}
    metrics = {
        name: compute_metrics(run, cases[name].settle_tolerance_m).to_dict()
        for name, run in runs.items()
    }
    paths = [
        _fig3(runs, out),
        _fig4(runs, out),
        _move_figure(
            ("without PO", runs["move_no_po"]),
            ("with PO", runs["move_po"]),
            "Fig 5: PCSMC on the 5 mm time-optimal move, without null motion",
            out / "fig5_observer.png",
        ),
        _move_figure(
            ("PO only", runs["move_po"]),
            ("PO + null motion", runs["move_po_null"]),
            "Fig 6: PCSMC with PO and null motion (fine stage held near neutral)",
            out / "fig6_null_motion.png",
        ),
    ]
    rate = base.control_rate_hz
    text = (
        "# Paper simulations: metrics\n\n"
        f"Control rate {rate:g} Hz, settle tolerance {base.settle_tolerance_m * 1e6:g} µm, "
        f"reference derating alpha = {base.trajectory.alpha:g}. Fig 3 cases: "
        f"{STEP_M * 1e6:g} µm step on the ideal plant; Figs 5-6: "
        f"{_targets(base)} time-optimal move under the perturbation set.\n\n" + _table(metrics)
    )
    table = out / "metrics.md"
    table.write_text(text)
    paths.append(table)
    return paths


def _targets(cfg: SimConfig) -> str:
    return ", ".join(f"{x * 1e3:g} mm" for x in cfg.trajectory.targets_m)
