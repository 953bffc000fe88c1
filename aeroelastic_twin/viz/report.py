"""Report folder of a discrepancy diagnosis: JSON, Markdown, PNG plots, updated YAML.

Computing is in aeroelastic_twin/discrepancy/; this module only writes what a :class:`Diagnosis`
holds. Plots use matplotlib's Agg backend (headless). Files written to ``out_dir``:

- ``diagnosis.json``: ``Diagnosis.to_dict()`` plus ``updated_model`` (path) and ``files``;
- ``report.md``: verdict, the steps of the sequential discovery (table and staircase),
  where the gap is, the ranking, the feature table before/after;
- ``updated_model.yaml``: the baseline with every accepted step (or unchanged);
- ``staircase.png``: the gap after each step, with the noise level (gap 1);
- ``time_histories.png``: measured versus old and new model, per free segment;
- ``damping_curves.png``: modal damping and frequency versus speed (measured, old, new);
- ``bifurcation.png``: LCO / oscillation amplitude versus speed (measured, old, new).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from aeroelastic_twin.discrepancy.features import MeasuredExperiment
from aeroelastic_twin.discrepancy.results import Diagnosis, detectability_table
from aeroelastic_twin.jsonable import jsonable
from aeroelastic_twin.physics.parameters import save_parameters
from aeroelastic_twin.viz.plotting import add_legend, pyplot, save_figure


def write_report(diag: Diagnosis, exp: MeasuredExperiment, out_dir: str | Path, *,
                 plots: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Write the report folder; returns the JSON document (also written to disk).

    Refuses a non-empty existing folder unless ``overwrite``.
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"report folder {out} exists and is not empty; refusing to overwrite it.")
    out.mkdir(parents=True, exist_ok=True)
    yaml_path = save_parameters(diag.updated, out / "updated_model.yaml", overwrite=True)
    files = {"updated_model": str(yaml_path)}
    if plots:
        files["staircase"] = str(plot_staircase(diag, out / "staircase.png"))
        files["time_histories"] = str(plot_time_histories(diag, exp, out / "time_histories.png"))
        files["damping_curves"] = str(plot_damping_curves(diag, out / "damping_curves.png"))
        files["bifurcation"] = str(plot_bifurcation(diag, exp, out / "bifurcation.png"))
    files = {k: v for k, v in files.items() if v != "None"}
    doc = diag.to_dict()
    doc["updated_model"] = str(yaml_path)
    doc["baseline_model"] = diag.baseline.name
    doc["experiment"] = {"name": exp.name, "source": exp.source, "segments": len(exp.segments),
                         "lco_points": len(exp.lco_points), "flutter_speed_mps": exp.flutter_speed_mps}
    doc["files"] = files
    (out / "diagnosis.json").write_text(json.dumps(jsonable(doc), indent=2))
    (out / "report.md").write_text(markdown(diag, exp, files))
    files["json"] = str(out / "diagnosis.json")
    files["markdown"] = str(out / "report.md")
    doc["files"] = files
    return doc


def _fmt(v: float, unit: str = "") -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.4g}{(' ' + unit) if unit else ''}"


def markdown(diag: Diagnosis, exp: MeasuredExperiment, files: dict[str, str]) -> str:
    """The Markdown report text."""
    L = [f"# Discrepancy diagnosis: {exp.name}", "",
         f"Baseline model: `{diag.baseline.name}` (aerodynamics {diag.baseline.aero}).",
         f"Training speeds (m/s): {', '.join(f'{u:g}' for u in diag.train_speeds) or '-'}; "
         f"held-out speeds (m/s): {', '.join(f'{u:g}' for u in diag.holdout_speeds) or 'none (scored on training)'}.",
         "", "## Verdict", "",
         f"**Missing effect: `{diag.missing_effect}`**.", "", "```", diag.reason, "```", ""]
    for eff, params in diag.parameters.items():
        for k, v in params.items():
            u = diag.uncertainty.get(eff, {}).get(k, math.nan)
            L.append(f"- {eff}.{k} = {v:.5g} +- {u:.2g} (1 sigma)")
    L += ["", f"Gap (RMS of z = (model - measured)/sigma over {diag.score_set} features; 1 = within noise): "
              f"**{diag.gap_before:.3g} -> {diag.gap_after:.3g}** (training {diag.gap_train_before:.3g} -> "
              f"{diag.gap_train_after:.3g}).", "",
          *_steps_table(diag), "## Where the baseline disagrees (|z| > 3)", ""]
    L += [f"- {w}" for w in diag.where] or ["- nowhere beyond noise"]
    L += ["", "## Detectability (what these data could have shown)", "", *detectability_table(diag.detectability)]
    L += ["", "## Ranking", "",
          "| candidate | k | AIC | evidence ratio | train gap | held-out gap | plausible | parameters | note |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in diag.ranking:
        ps = "; ".join(f"{k}={v:.4g}" for p in r.parameters.values() for k, v in p.items())
        L.append(f"| {r.name} | {r.n_params} | {r.aic:.1f} | {r.evidence_ratio:.3g} | {_fmt(r.gap_train)} | "
                 f"{_fmt(r.gap_heldout)} | {'yes' if r.plausible else 'no'} | {ps} | {r.note} |")
    L += ["", "## Signatures", "", "```", json.dumps(jsonable(diag.signatures), indent=1), "```", "",
          "## Features, before and after", "",
          "| feature | speed (m/s) | measured | sigma | old model | new model | z old | z new | held out |",
          "|---|---|---|---|---|---|---|---|---|"]
    for g in sorted(diag.features, key=lambda g: -abs(g.z_before))[:80]:
        L.append(f"| {g.name} | {g.speed_mps:.4g} | {_fmt(g.measured)} | {_fmt(g.sigma)} | {_fmt(g.before)} | "
                 f"{_fmt(g.after)} | {g.z_before:+.2f} | {g.z_after:+.2f} | {'yes' if g.heldout else ''} |")
    if len(diag.features) > 80:
        L.append(f"\n({len(diag.features) - 80} smaller gaps omitted; all are in diagnosis.json.)")
    L += ["", "## Files", ""] + [f"- {k}: `{Path(v).name}`" for k, v in files.items()]
    return "\n".join(L) + "\n"


def _steps_table(diag: Diagnosis) -> list[str]:
    """Markdown lines of the sequential-discovery table (the staircase in numbers)."""
    L = ["## Steps (sequential discovery)", "",
         f"| step | effect | parameters (1 sigma) | {diag.score_set} gap before | after | excess explained |",
         "|---|---|---|---|---|---|"]
    for i, st in enumerate(diag.steps, start=1):
        ps = "; ".join(f"{e}.{k} = {v:.5g} +- {st.uncertainty.get(e, {}).get(k, math.nan):.2g}"
                       for e, p in st.parameters.items() for k, v in p.items()) or "-"
        L.append(f"| {i} | {st.effect} | {ps} | {st.gap_before:.3g} | {st.gap_after:.3g} | "
                 f"{_fmt(100 * st.explained)} % |")
    if not diag.steps:
        L.append(f"| - | {diag.missing_effect} | - | {diag.gap_before:.3g} | {diag.gap_after:.3g} | - |")
    return L + [""]


def plot_staircase(diag: Diagnosis, path: Path) -> Path | None:
    """The gap after each accepted step, from the baseline; gap 1 is the noise level."""
    if not diag.steps:
        return None
    plt = pyplot()
    gaps = [diag.steps[0].gap_before] + [s.gap_after for s in diag.steps]
    labels = ["baseline"] + [s.effect.replace("+", "+\n") for s in diag.steps]
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(gaps), 3.6))
    x = np.arange(len(gaps))
    ax.step(x, gaps, where="mid", color="tab:blue")
    ax.plot(x, gaps, "o", color="tab:blue")
    ax.axhline(1.0, color="0.4", ls=":", label="noise (gap 1)")
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel(f"{diag.score_set} gap (RMS z)")
    add_legend(ax, fontsize=8)
    ax.grid(alpha=0.3, which="both")
    save_figure(fig, path, dpi=90)
    return path


def plot_measured_bifurcation(points: list, hopf: Any, path: Path) -> Path | None:
    """A campaign's measured amplitudes versus speed by branch, with the Hopf line fit.

    ``points``: discrepancy.bifurcation.BifurcationPoint; ``hopf``: its HopfFit or None.
    """
    use_h = any(math.isfinite(p.plunge_amplitude_m) for p in points)
    key, unit = ("plunge_amplitude_m", "m") if use_h else ("pitch_amplitude_rad", "rad")
    rows = [p for p in points if math.isfinite(getattr(p, key))]
    if not rows:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for branch, mk in (("stable", "o"), ("unstable", "s"), ("free", "^")):
        sel = [p for p in rows if p.branch == branch]
        if sel:
            ax.plot([p.speed_mps for p in sel], [getattr(p, key) for p in sel], "k" + mk, mfc="none" if
                    branch == "unstable" else "k", ls="none", label=f"measured ({branch})")
    if hopf is not None and hopf.signal == ("h" if use_h else "alpha"):
        un = [p.speed_mps for p in rows if p.branch == "unstable"]
        U = np.linspace(min(un), hopf.hopf_speed_mps, 50)
        A = np.sqrt(np.maximum(hopf.slope * (U - hopf.hopf_speed_mps), 0.0))
        ax.plot(U, A, "tab:red", ls=":", label="A^2 linear in U (unstable)")
        ax.errorbar([hopf.hopf_speed_mps], [0.0], xerr=[hopf.sigma_mps], fmt="rv",
                    label=f"Hopf {hopf.hopf_speed_mps:.2f} +- {hopf.sigma_mps:.2f} m/s")
    ax.set_xlabel("speed U (m/s)")
    ax.set_ylabel(f"LCO amplitude ({unit})")
    ax.grid(alpha=0.3)
    add_legend(ax, fontsize=7)
    save_figure(fig, path, dpi=90)
    return path


def plot_time_histories(diag: Diagnosis, exp: MeasuredExperiment, path: Path) -> Path | None:
    """Pitch of each free segment: measured, baseline replay, updated replay."""
    free = [s for s in exp.segments if not s.controlled]
    old = diag.evaluations.get("baseline")
    new = diag.evaluations.get("updated")
    if not free or old is None or not old.replayed:
        return None
    plt = pyplot()
    n = len(free)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), sharex=True, squeeze=False)
    for ax, seg, ro in zip(axes[:, 0], free, old.replayed):
        ax.plot(seg.t_alpha, seg.alpha, color="0.3", lw=0.8, label="measured")
        ax.plot(ro.t_alpha, ro.alpha, color="tab:red", lw=0.9, ls="--", label="old model")
        if new is not None and new.replayed:
            rn = min(new.replayed, key=lambda r: abs(r.speed_mps - seg.speed_mps))
            ax.plot(rn.t_alpha, rn.alpha, color="tab:blue", lw=0.9, label="new model")
        held = any(abs(seg.speed_mps - u) < 1e-3 for u in diag.holdout_speeds)
        ax.set_ylabel("alpha (rad)")
        ax.set_title(f"U = {seg.speed_mps:.3g} m/s{' (held out)' if held else ''}", fontsize=9)
    add_legend(axes[0, 0], fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time in segment (s)")
    save_figure(fig, path, dpi=90)
    return path


def _by_speed(diag: Diagnosis, kind: str, signal: str) -> tuple[np.ndarray, ...]:
    rows = [g for g in diag.features if g.kind == kind and g.signal == signal]
    if not rows:
        return (np.zeros(0),) * 4
    speeds = sorted({round(g.speed_mps, 6) for g in rows})
    out = []
    for attr in ("measured", "before", "after"):
        out.append(np.array([np.nanmean([getattr(g, attr) for g in rows if abs(g.speed_mps - u) < 1e-6])
                             for u in speeds]))
    return (np.array(speeds), *out)


def plot_damping_curves(diag: Diagnosis, path: Path) -> Path | None:
    """Modal damping ratio and frequency of the free decays versus speed."""
    U, m, b, a = _by_speed(diag, "damping", "alpha")
    Uf, fm, fb, fa = _by_speed(diag, "frequency", "alpha")
    if U.size == 0 and Uf.size == 0:
        return None
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, x, ys, ylabel in ((ax1, U, (m, b, a), "damping ratio (-)"),
                              (ax2, Uf, (fm, fb, fa), "frequency (Hz)")):
        if x.size:
            ax.plot(x, ys[0], "ko", label="measured")
            ax.plot(x, ys[1], "r--s", mfc="none", label="old model")
            ax.plot(x, ys[2], "b-^", mfc="none", label="new model")
        ax.set_xlabel("speed U (m/s)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    add_legend(ax1, fontsize=8)
    save_figure(fig, path, dpi=90)
    return path


def plot_bifurcation(diag: Diagnosis, exp: MeasuredExperiment, path: Path) -> Path | None:
    """Amplitude versus speed: measured LCOs (or first-window amplitudes) and both models.

    Where the models have an LCO branch (harmonic balance), it is drawn (solid stable,
    dotted unstable).
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    drawn = False
    lco = [g for g in diag.features if g.kind == "lco_amplitude" and g.signal == "h"]
    if lco:
        for br_name, mk in (("stable", "o"), ("unstable", "s")):
            rows = [g for g in lco if f".{br_name}." in g.name]
            if rows:
                ax.plot([g.speed_mps for g in rows], [g.measured for g in rows], "k" + mk, ls="none",
                        label=f"measured ({br_name})")
        for key, color, label in (("baseline", "tab:red", "old model"), ("updated", "tab:blue", "new model")):
            ev = diag.evaluations.get(key)
            br = ev.branch if ev is not None else None
            if br is None:
                continue
            U = br.speed_mps
            for stable, ls in ((True, "-"), (False, ":")):
                y = np.where(br.stable == stable, br.plunge_amplitude_m, np.nan)
                ax.plot(U, y, color=color, ls=ls, label=f"{label} ({'stable' if stable else 'unstable'})")
        ax.set_ylabel("plunge LCO amplitude (m)")
        # Frame the measured points and the Hopf speed, not the whole computed branch.
        speeds = [g.speed_mps for g in lco]
        hopf = [ev.branch.hopf_speed_mps for ev in diag.evaluations.values() if ev.branch is not None]
        ax.set_xlim(0.85 * min(speeds), 1.08 * max(speeds + hopf))
        ax.set_ylim(0.0, 1.6 * max(g.measured for g in lco))
        drawn = True
    else:
        U, m, b, a = _by_speed(diag, "amplitude", "alpha")
        if U.size:
            ax.plot(U, m, "ko", label="measured")
            ax.plot(U, b, "r--s", mfc="none", label="old model")
            ax.plot(U, a, "b-^", mfc="none", label="new model")
            ax.set_ylabel("mean pitch amplitude over windows (rad)")
            drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("speed U (m/s)")
    ax.grid(alpha=0.3)
    add_legend(ax, fontsize=7)
    save_figure(fig, path, dpi=90)
    return path
