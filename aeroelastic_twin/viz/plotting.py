"""Plots of results (matplotlib, Agg backend: headless). Computing lives elsewhere."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from aeroelastic_twin.physics.flutter import FlutterResult, RootLocus


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_root_locus(loci: Sequence[tuple[str, RootLocus, FlutterResult | None]], path: Path) -> Path:
    """Root locus (paper Fig. 3 style): Re vs Im of the tracked modes over speed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    styles = ["-", "--", ":", "-."]
    for i, (label, locus, result) in enumerate(loci):
        for j, mode in enumerate(locus.mode_names):
            lam = locus.eigenvalues[:, j]
            ax.plot(lam.real, lam.imag, styles[i % 4], color=f"C{j}", label=f"{label}: {mode} mode")
        if result is not None:
            lam_f = result.flutter_eigenvalue
            ax.plot(lam_f.real, abs(lam_f.imag), "ko", ms=5)
            ax.annotate(f"U_f = {result.flutter_speed_mps:.3f} m/s", (lam_f.real, abs(lam_f.imag)),
                        textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("Re(lambda) (1/s)")
    ax.set_ylabel("Im(lambda) (rad/s)")
    ax.set_title(f"Root locus, U = {loci[0][1].speeds[0]:.1f} to {loci[0][1].speeds[-1]:.1f} m/s")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_damping(loci: Sequence[tuple[str, RootLocus, FlutterResult | None]], path: Path) -> Path:
    """Damping ratio and frequency vs speed (paper Fig. 4 style)."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    styles = ["-", "--", ":", "-."]
    for i, (label, locus, result) in enumerate(loci):
        for j, mode in enumerate(locus.mode_names):
            ax1.plot(locus.speeds, 100 * locus.damping_ratios[:, j], styles[i % 4], color=f"C{j}",
                     label=f"{label}: {mode}")
            ax2.plot(locus.speeds, locus.frequencies_hz[:, j], styles[i % 4], color=f"C{j}")
        if result is not None:
            ax1.axvline(result.flutter_speed_mps, color="k", ls=styles[i % 4], lw=0.8)
            ax2.plot(result.flutter_speed_mps, result.flutter_frequency_hz, "ko", ms=4)
    ax1.axhline(0.0, color="k", lw=0.8)
    ax1.set_ylabel("damping ratio zeta (%)")
    ax1.set_title("Modal damping and frequency vs speed (negative damping: flutter)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_xlabel("U (m/s)")
    ax2.set_ylabel("frequency (Hz)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def speeds_for_plot(results: Sequence[FlutterResult | None], n: int = 400) -> np.ndarray:
    """A speed grid reaching 25% past the highest flutter speed found."""
    top = max([r.flutter_speed_mps for r in results if r is not None] or [20.0])
    return np.linspace(0.05, 1.25 * top, n)


def plot_session(series: dict[str, tuple[np.ndarray, np.ndarray]], estimates: dict[str, np.ndarray],
                 actual_flutter_speed_mps: float, path: Path) -> Path:
    """Overview of a live session: speed, response, flutter prediction and LCO amplitude.

    ``series`` maps 'airspeed', 'alpha', 'h' to (t s, values SI); ``estimates`` holds the
    estimator's rows by ESTIMATE_LAYOUT name (stamp_s, predicted_flutter_speed_mps, ...).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    t, U = series["airspeed"]
    axes[0].plot(t, U, "k-", lw=1.2, label="tunnel speed")
    if np.isfinite(actual_flutter_speed_mps):
        for ax in (axes[0], axes[2]):
            ax.axhline(actual_flutter_speed_mps, color="C3", ls="--", lw=1,
                       label=f"rig flutter speed {actual_flutter_speed_mps:.2f} m/s")
    axes[0].set_ylabel("U (m/s)")
    t, a = series["alpha"]
    axes[1].plot(t, a, lw=0.5, color="C0", label="pitch alpha (rad)")
    axes[1].set_ylabel("alpha (rad)")
    ax_h = axes[1].twinx()
    t, h = series["h"]
    ax_h.plot(t, 1e3 * h, lw=0.5, color="C1", alpha=0.7)
    ax_h.set_ylabel("h (mm)", color="C1")
    te = estimates["stamp_s"]
    pred = estimates["predicted_flutter_speed_mps"]
    lo = estimates["predicted_flutter_speed_low_mps"]
    hi = estimates["predicted_flutter_speed_high_mps"]
    top = 2.0 * np.nanmax(U) if U.size else 20.0
    axes[2].fill_between(te, np.clip(lo, 0, top), np.clip(hi, 0, top), color="C2", alpha=0.25,
                         step="post", label="95 % band")
    axes[2].plot(te, pred, "C2.-", ms=2, lw=1, label="predicted flutter speed")
    axes[2].plot(series["airspeed"][0], series["airspeed"][1], "k-", lw=0.8, alpha=0.5, label="tunnel speed")
    finite = np.concatenate([pred[np.isfinite(pred)], [actual_flutter_speed_mps]])
    finite = finite[np.isfinite(finite)]
    if finite.size:
        axes[2].set_ylim(0.8 * finite.min(), 1.25 * finite.max())
    axes[2].set_ylabel("U_f (m/s)")
    axes[3].plot(te, estimates["lco_predicted_pitch_amplitude_rad"], "C4-", label="LCO pitch amplitude, normal form")
    axes[3].plot(te, estimates["lco_measured_pitch_amplitude_rad"], "C0.", ms=3, label="pitch amplitude, measured")
    axes[3].set_ylabel("amplitude (rad)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    axes[0].set_title("Twin session: speed schedule, response, flutter prediction, LCO")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
