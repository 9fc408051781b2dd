"""Matplotlib figures of a :class:`~dualstage_ros.core.metrics.RunData` (Agg backend, PNG).

Used by ``dualstage simulate --plot``, ``dualstage run`` and ``dualstage report``.
:func:`plot_run` writes one PNG per quantity:

- ``tracking.png``: reference ``y_r`` vs end point ``y = y1 + y2`` and coarse ``y1`` [mm];
- ``error.png``: end-point error ``e = y - y_r`` [um] (with the settle band when known);
- ``fine_stroke.png``: fine-stage stroke ``y2`` [um] with the stroke limit;
- ``inputs.png``: normalized inputs ``u1``, ``u2`` with the limits +-1;
- ``perturbation.png``: observer estimates ``psi_hat_j`` vs true ``psi_j`` (when recorded).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from .core.metrics import RunData

__all__ = ["PSI_HAT_LABELS", "plot_run", "psi_hat", "save"]

#: internals labels of the observer estimates (normalized), coarse and fine
PSI_HAT_LABELS = ("psi_hat1", "psi_hat2")

COLORS = {
    "ref": "black",
    "y": "tab:blue",
    "y1": "tab:orange",
    "u1": "tab:orange",
    "u2": "tab:blue",
    "limit": "tab:red",
}


def psi_hat(run: RunData) -> tuple[Any, Any] | None:
    """The observer estimates ``(psi_hat1, psi_hat2)`` of ``run`` or ``None`` if not recorded."""
    cols = [run.internal(lab) for lab in PSI_HAT_LABELS]
    if cols[0] is None or cols[1] is None:
        return None
    return cols[0], cols[1]


def _ms(run: RunData) -> Any:
    return run.t * 1e3


def save(fig: Any, path: Path) -> Path:
    """Save ``fig`` as PNG at ``path`` and close it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _new(title: str, ylabel: str) -> tuple[Any, Any]:
    fig, ax = plt.subplots(figsize=(8.0, 4.2), layout="constrained")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _mark_reference_end(ax: Any, run: RunData) -> None:
    tf = run.info.get("t_final_s")
    if tf is not None and math.isfinite(tf) and tf > 0.0:
        ax.axvline(tf * 1e3, color="gray", ls=":", lw=1.0, label="reference end")


def plot_run(run: RunData, out_dir: Path | str, title: str = "", prefix: str = "") -> list[Path]:
    """Write the PNG figures of ``run`` into ``out_dir``; return their paths.

    ``prefix`` is prepended to every file name (several runs in one directory).
    """
    out = Path(out_dir)
    head = f"{title}\n" if title else ""
    ms = _ms(run)
    paths: list[Path] = []

    fig, ax = _new(head + "reference and end point", "position [mm]")
    ax.plot(ms, run.yr * 1e3, color=COLORS["ref"], ls="--", lw=1.2, label="reference $y_r$")
    ax.plot(ms, run.y * 1e3, color=COLORS["y"], lw=1.2, label="end point $y = y_1 + y_2$")
    ax.plot(ms, run.y1 * 1e3, color=COLORS["y1"], lw=1.0, alpha=0.8, label="coarse $y_1$")
    _mark_reference_end(ax, run)
    ax.legend(loc="best", fontsize=8)
    paths.append(save(fig, out / f"{prefix}tracking.png"))

    fig, ax = _new(head + "end-point error", "error $e = y - y_r$ [µm]")
    ax.plot(ms, run.error * 1e6, color=COLORS["y"], lw=1.0, label="$e$")
    tol = run.info.get("settle_tolerance_m")
    if tol is not None and math.isfinite(tol):
        for sgn in (1.0, -1.0):
            ax.axhline(
                sgn * tol * 1e6,
                color="gray",
                ls="--",
                lw=0.8,
                label="settle band" if sgn > 0 else None,
            )
    _mark_reference_end(ax, run)
    ax.legend(loc="best", fontsize=8)
    paths.append(save(fig, out / f"{prefix}error.png"))

    fig, ax = _new(head + "fine-stage stroke", "fine stage $y_2$ [µm]")
    ax.plot(ms, run.y2 * 1e6, color=COLORS["y"], lw=1.0, label="$y_2$ (relative to carriage)")
    stroke = run.info.get("fine_stroke_m")
    if stroke is not None and math.isfinite(stroke):
        peak = float(np.max(np.abs(run.y2))) if len(run) else 0.0
        if peak > 0.3 * stroke:  # draw the limit when it is within reach, else note it
            for sgn in (1.0, -1.0):
                ax.axhline(
                    sgn * stroke * 1e6,
                    color=COLORS["limit"],
                    ls="--",
                    lw=1.0,
                    label="stroke limit" if sgn > 0 else None,
                )
        else:
            ax.text(
                0.99,
                0.02,
                f"stroke limit ±{stroke * 1e6:g} µm (off scale)",
                transform=ax.transAxes,
                ha="right",
                va="bottom",
                fontsize=8,
                color=COLORS["limit"],
            )
    _mark_reference_end(ax, run)
    ax.legend(loc="best", fontsize=8)
    paths.append(save(fig, out / f"{prefix}fine_stroke.png"))

    fig, ax = _new(head + "control inputs", "normalized input u [-]")
    ax.step(ms, run.u[:, 0], where="post", color=COLORS["u1"], lw=1.0, label="$u_1$ coarse")
    ax.step(ms, run.u[:, 1], where="post", color=COLORS["u2"], lw=1.0, label="$u_2$ fine")
    ax.axhline(1.0, color=COLORS["limit"], ls="--", lw=0.8, label="limit ±1")
    ax.axhline(-1.0, color=COLORS["limit"], ls="--", lw=0.8)
    ax.set_ylim(-1.15, 1.15)
    ax.legend(loc="best", fontsize=8)
    paths.append(save(fig, out / f"{prefix}inputs.png"))

    est = psi_hat(run)
    if est is not None or run.psi is not None:
        fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.6), sharex=True, layout="constrained")
        fig.suptitle(head + "perturbation: observer estimate vs true", fontsize=10)
        for j, ax in enumerate(axes):
            name = ("coarse", "fine")[j]
            if run.psi is not None:
                ax.plot(ms, run.psi[:, j], color="black", lw=1.2, label=f"true $\\psi_{j + 1}$")
            if est is not None:
                ax.plot(
                    ms,
                    est[j],
                    color="tab:green",
                    lw=1.0,
                    ls="--",
                    label=f"estimate $\\hat\\Psi_{j + 1}$",
                )
            ax.set_ylabel(f"{name} [normalized]")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        axes[-1].set_xlabel("time [ms]")
        paths.append(save(fig, out / f"{prefix}perturbation.png"))
    return paths


def overlay(
    runs: Sequence[tuple[str, RunData]],
    quantity: str,
    ax: Any,
    scale: float = 1.0,
    styles: Sequence[dict[str, Any]] = (),
) -> None:
    """Plot ``quantity`` (``y``, ``error``, ``y1``, ``y2``, ``u1``, ``u2``, ``yr``) of several
    labelled runs on ``ax``, times in ms, values multiplied by ``scale``."""
    for i, (label, run) in enumerate(runs):
        if quantity in ("u1", "u2"):
            values = run.u[:, 0 if quantity == "u1" else 1]
        else:
            values = getattr(run, quantity)
        style = dict(styles[i]) if i < len(styles) else {}
        style.setdefault("lw", 1.1)
        ax.plot(_ms(run), values * scale, label=label, **style)
