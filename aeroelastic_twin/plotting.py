"""Plots of results (matplotlib, Agg backend: headless). Computing lives elsewhere."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .flutter import FlutterResult, RootLocus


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
