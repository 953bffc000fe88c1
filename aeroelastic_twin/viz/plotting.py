"""Plots of results (matplotlib, Agg backend: headless). Computing lives elsewhere."""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aeroelastic_twin.nonlinear.continuation import BranchPoint
from aeroelastic_twin.physics.flutter import FlutterResult, RootLocus


def pyplot():
    """matplotlib.pyplot on the headless Agg backend: the one place viz/ sets it up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def add_legend(ax, **kwargs) -> None:
    """A legend when the axes hold labelled artists (matplotlib warns on an empty one)."""
    if ax.get_legend_handles_labels()[1]:
        ax.legend(**kwargs)


def save_figure(fig, path, *, dpi: int) -> None:
    """Lay out, write the PNG at ``dpi`` and close the figure (frees its memory)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_root_locus(loci: Sequence[tuple[str, RootLocus, FlutterResult | None]], path: Path) -> Path:
    """Root locus (paper Fig. 3 style): Re vs Im of the tracked modes over speed."""
    plt = pyplot()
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
    add_legend(ax, fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path, dpi=120)
    return path


def plot_damping(loci: Sequence[tuple[str, RootLocus, FlutterResult | None]], path: Path) -> Path:
    """Damping ratio and frequency vs speed (paper Fig. 4 style)."""
    plt = pyplot()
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
    add_legend(ax1, fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_xlabel("U (m/s)")
    ax2.set_ylabel("frequency (Hz)")
    ax2.grid(alpha=0.3)
    save_figure(fig, path, dpi=120)
    return path


def speeds_for_plot(results: Sequence[FlutterResult | None], n: int = 400) -> np.ndarray:
    """A speed grid reaching 25% past the highest flutter speed found."""
    top = max([r.flutter_speed_mps for r in results if r is not None] or [20.0])
    return np.linspace(0.05, 1.25 * top, n)


def plot_session(series: dict[str, tuple[np.ndarray, np.ndarray]], estimates: dict[str, np.ndarray],
                 actual_flutter_speed_mps: float, path: Path) -> Path:
    """Overview of a live session: speed, response, flutter prediction and LCO amplitude.

    ``series`` maps 'airspeed', 'alpha', 'h' to (t s, values SI); ``estimates`` holds the
    estimates as columns by Estimate field (interface.estimate_columns: stamp_s,
    predicted_flutter_speed_mps, ...).
    """
    plt = pyplot()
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
        add_legend(ax, fontsize=8, loc="upper left")
    axes[0].set_title("Twin session: speed schedule, response, flutter prediction, LCO")
    save_figure(fig, path, dpi=110)
    return path


def plot_branch(points: list[BranchPoint], path, measured: list[dict] | None = None,
                title: str = "") -> None:
    """PNG of plunge and pitch amplitude versus speed: stable solid, unstable dashed,
    measured LCOs (dicts with speed_mps, plunge_amplitude_m, pitch_amplitude_rad?, branch)
    as markers."""
    plt = pyplot()

    U = np.array([p.speed_mps for p in points])
    hA = np.array([p.plunge_amplitude_m for p in points]) * 1e3
    aA = np.array([p.pitch_amplitude_rad for p in points])
    st = np.array([p.stable for p in points])
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for ax, y, label in ((axes[0], hA, "plunge amplitude (mm)"), (axes[1], aA, "pitch amplitude (rad)")):
        for flag, style, name in ((True, "-", "stable"), (False, "--", "unstable")):
            yy = np.where(st == flag, y, np.nan)
            # include the neighbour at a stability change so segments join
            ax.plot(U, yy, style, color="C0" if flag else "C3", label=f"model, {name}")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if measured:
        for m in measured:
            mk, col = ("o", "k") if m["branch"] == "stable" else ("s", "C1")
            axes[0].plot(m["speed_mps"], 1e3 * m["plunge_amplitude_m"], mk, color=col, mfc="none")
            if m.get("pitch_amplitude_rad") is not None:
                axes[1].plot(m["speed_mps"], m["pitch_amplitude_rad"], mk, color=col, mfc="none")
        axes[0].plot([], [], "o", color="k", mfc="none", label="measured, stable")
        axes[0].plot([], [], "s", color="C1", mfc="none", label="measured, unstable")
    add_legend(axes[0], fontsize=8)
    axes[1].set_xlabel("speed (m/s)")
    if title:
        axes[0].set_title(title)
    save_figure(fig, path, dpi=100)


def _overlay_model_modes(ax_f, ax_z, params: Any, speeds: Sequence[float]) -> None:
    """The model's frequencies (Hz) and damping ratios (-) from half the lowest to 1.2x
    the highest measured speed (m/s), in grey."""
    from aeroelastic_twin.physics.flutter import root_locus
    from aeroelastic_twin.physics.model import AeroelasticModel

    U = np.linspace(max(0.1, 0.5 * min(speeds)), 1.2 * max(speeds), 200)
    loc = root_locus(AeroelasticModel(params), U)
    for j in range(loc.frequencies_hz.shape[1]):
        ax_f.plot(U, loc.frequencies_hz[:, j], "-", color="0.6", lw=1,
                  label="model" if j == 0 else None)
        ax_z.plot(U, loc.damping_ratios[:, j], "-", color="0.6", lw=1)


def _plot_identified_modes(ax_f, ax_z, rows: list) -> None:
    """Identified frequency (Hz) and damping ratio (-) with their std, per mode and sweep."""
    for sweep, marker in (("up", "o"), ("down", "v")):
        sel = [r for r in rows if r.segment.direction == sweep]
        if not sel:
            continue
        for j in range(2):
            u = [r.segment.speed_mps for r in sel if r.modes.frequencies_hz.size > j]
            f = [r.modes.frequencies_hz[j] for r in sel if r.modes.frequencies_hz.size > j]
            z = [r.modes.damping_ratios[j] for r in sel if r.modes.damping_ratios.size > j]
            fs = [r.modes.frequency_std_hz[j] for r in sel if r.modes.frequencies_hz.size > j]
            zs = [r.modes.damping_std[j] for r in sel if r.modes.damping_ratios.size > j]
            ax_f.errorbar(u, f, yerr=np.nan_to_num(fs), fmt=marker, color=f"C{j}", ms=5,
                          label=f"mode {j + 1} ({sweep})")
            ax_z.errorbar(u, z, yerr=np.nan_to_num(zs), fmt=marker, color=f"C{j}", ms=5)


def _mark_predicted_flutter(ax_f, ax_z, speed_mps: float) -> None:
    """A dashed line at the predicted flutter speed (m/s), if there is one."""
    if math.isfinite(speed_mps):
        for ax in (ax_f, ax_z):
            ax.axvline(speed_mps, color="C3", ls="--", lw=1)
        ax_z.text(speed_mps, ax_z.get_ylim()[1], " predicted U_f", color="C3", va="top", fontsize=8)


def _save(plt, fig, path: Path) -> str:
    """Lay out, write at 110 dpi and close the figure; the path as a string."""
    save_figure(fig, str(path), dpi=110)
    return str(path)


def _plot_modes_vs_speed(plt, result: Any, out: Path, params: Any) -> str:
    """modes.png: identified modes against speed, the model's overlaid if ``params``."""
    rows = [r for r in result.segments if r.modes is not None]
    fig, (ax_f, ax_z) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    if params is not None:
        _overlay_model_modes(ax_f, ax_z, params, [r.segment.speed_mps for r in result.segments])
    _plot_identified_modes(ax_f, ax_z, rows)
    _mark_predicted_flutter(ax_f, ax_z, result.predicted_flutter_speed_mps)
    ax_z.axhline(0, color="k", lw=0.5)
    ax_f.set_ylabel("frequency (Hz)")
    ax_z.set_ylabel("damping ratio (-)")
    ax_z.set_xlabel("airspeed U (m/s)")
    add_legend(ax_f, fontsize=7)
    ax_f.set_title("identified modes vs speed")
    return _save(plt, fig, out / "modes.png")


def _overlay_model_branch(ax_a, ax_h, params: Any) -> None:
    """The model's LCO amplitude branch (rad, m) and Hopf speed, or why it is missing."""
    try:
        from aeroelastic_twin.nonlinear.continuation import amplitude_branch
        from aeroelastic_twin.physics.model import AeroelasticModel

        br = amplitude_branch(AeroelasticModel(params), np.linspace(1e-3, 0.2, 200))
        for stable, ls in ((True, "-"), (False, "--")):
            m = np.where(br.stable == stable, 1.0, np.nan)
            ax_a.plot(br.speed_mps * m, br.pitch_amplitude_rad * m, ls, color="0.5", lw=1,
                      label=f"model ({'stable' if stable else 'unstable'})")
            ax_h.plot(br.speed_mps * m, br.plunge_amplitude_m * m, ls, color="0.5", lw=1)
        for ax in (ax_a, ax_h):
            ax.axvline(br.hopf_speed_mps, color="0.5", ls=":", lw=1)
    except Exception as exc:  # noqa: BLE001 - the overlay is optional; say why it is missing
        ax_a.text(0.02, 0.95, f"model branch unavailable: {exc}", transform=ax_a.transAxes,
                  fontsize=7, va="top")


def _plot_bifurcation(plt, result: Any, out: Path, params: Any) -> str:
    """bifurcation.png: measured amplitudes per sweep, the model's branch if ``params``."""
    from aeroelastic_twin.session.analysis import bifurcation_table

    table = bifurcation_table(result)
    fig, (ax_a, ax_h) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    if params is not None:
        _overlay_model_branch(ax_a, ax_h, params)
    for sweep, marker in (("up", "o"), ("down", "v")):
        sel = [r for r in table if r["direction"] == sweep]
        ax_a.plot([r["speed_mps"] for r in sel], [r["alpha_amplitude_rad"] for r in sel], marker,
                  label=f"measured ({sweep})")
        ax_h.plot([r["speed_mps"] for r in sel], [r["h_amplitude_m"] for r in sel], marker)
    ax_a.set_ylabel("pitch amplitude (rad)")
    ax_h.set_ylabel("plunge amplitude (m)")
    ax_h.set_xlabel("airspeed U (m/s)")
    add_legend(ax_a, fontsize=7)
    ax_a.set_title("bifurcation diagram (half peak-to-peak)")
    return _save(plt, fig, out / "bifurcation.png")


def plot_analysis(result: Any, out: Path, params: Any = None) -> dict[str, str]:
    """modes.png (frequency and damping vs speed) and bifurcation.png; model overlaid if given.

    Returns {"modes_png": path, "bifurcation_png": path}.
    """
    plt = pyplot()
    return {"modes_png": _plot_modes_vs_speed(plt, result, out, params),
            "bifurcation_png": _plot_bifurcation(plt, result, out, params)}
