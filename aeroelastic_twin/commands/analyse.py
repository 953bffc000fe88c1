"""``aeroelastic-twin analyse BAG``: offline analysis of a recorded session.

Splits the session into constant-speed segments; per segment, modal frequencies and
damping (SSI-cov) or LCO amplitude, RMS, mean and frequency; the flutter speed predicted
as speed rises; the LCO onset speed (up and down sweeps apart). Writes, into ``--out``
(default ``<BAG>_analysis``): analysis.json, segments.csv, modes.png (damping and
frequency vs speed) and bifurcation.png (measured, with the model's when ``--config`` is
given); ``--rrd FILE`` also logs the session and results to a Rerun recording.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyse", aliases=["analyze"], help="analyse a recorded session (rosbag2)",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="rosbag2 folder (ours, ros2 bag record, or import-mat)")
    p.add_argument("--config", help="rig YAML of the model to compare with (path or shipped name)")
    p.add_argument("--namespace", default="", help="namespace of the sensor topics")
    p.add_argument("--out", help="output folder (created; default <BAG>_analysis)")
    p.add_argument("--rrd", help="also write a Rerun .rrd recording here")
    p.add_argument("--settle", type=float, default=None, metavar="S",
                   help="seconds skipped at the start of each segment (default 5)")
    p.add_argument("--min-segment", type=float, default=None, metavar="S",
                   help="shortest constant-speed segment analysed (s, default 6)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import warnings

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session
    from aeroelastic_twin.cli import _jsonable, print_json

    settings = AnalysisSettings(**{k: v for k, v in (("settle_s", args.settle),
                                                       ("min_segment_s", args.min_segment))
                                   if v is not None})
    params = None
    if args.config:
        from aeroelastic_twin.physics.parameters import load_parameters

        params = load_parameters(args.config)
    bag = Path(args.bag)
    out = Path(args.out) if args.out else bag.with_name(bag.name + "_analysis")
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"--out {out} exists and is not empty; not writing over it")
    if args.rrd and Path(args.rrd).exists():
        raise FileExistsError(f"--rrd {args.rrd} exists already; not writing over it")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", bagio.BagWarning)
        session = bagio.read_session(bag, namespace=args.namespace)
    for w in caught:
        print(f"aeroelastic-twin analyse: warning: {w.message}", file=sys.stderr)
    result = analyse_session(session, settings, params=params)
    out.mkdir(parents=True, exist_ok=True)
    payload = result.to_dict()
    payload["warnings"] = [str(w.message) for w in caught]
    files = {"json": str(out / "analysis.json"), "csv": str(out / "segments.csv")}
    if not args.no_plots:
        files.update(write_plots(result, out, params))
    if args.rrd:
        files["rrd"] = str(write_rrd(session, result, Path(args.rrd)))
    payload["files"] = files
    write_csv(result, out / "segments.csv")
    (out / "analysis.json").write_text(json.dumps(_jsonable(payload), indent=2))
    if args.json:
        print_json(payload)
    else:
        print(summary_text(result, out))
    return 0


def summary_text(result: Any, out: Path) -> str:
    lines = [f"{len(result.segments)} segments; results in {out}"]
    for r in result.segments:
        s = r.segment
        if r.is_lco:
            a = r.lco.get("alpha", {})
            what = (f"LCO pitch amplitude {a.get('amplitude', math.nan):.4g} rad at "
                    f"{a.get('frequency_hz', math.nan):.3f} Hz")
        elif r.modes is not None:
            what = ", ".join(f"{f:.3f} Hz / zeta {z:.4f}" for f, z in
                             zip(r.modes.frequencies_hz, r.modes.damping_ratios))
        else:
            what = r.note
        lines.append(f"  {s.speed_mps:7.3f} m/s {s.direction:>4} [{s.start_s:.1f}, {s.end_s:.1f}] s: {what}")
    lines.append(f"predicted flutter speed: {result.predicted_flutter_speed_mps:.4g} m/s; "
                 f"LCO onset: {result.lco_onset_speed_mps:.4g} m/s")
    return "\n".join(lines)


def write_csv(result: Any, path: Path) -> None:
    from aeroelastic_twin.session.analysis import CSV_COLUMNS, csv_rows

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(csv_rows(result))


def write_plots(result: Any, out: Path, params: Any = None) -> dict[str, str]:
    """modes.png (frequency and damping vs speed) and bifurcation.png; model overlaid if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from aeroelastic_twin.session.analysis import bifurcation_table

    files: dict[str, str] = {}
    rows = [r for r in result.segments if r.modes is not None]
    fig, (ax_f, ax_z) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    speeds_all = [r.segment.speed_mps for r in result.segments]
    if params is not None:
        from aeroelastic_twin.physics.flutter import root_locus
        from aeroelastic_twin.physics.model import AeroelasticModel

        U = np.linspace(max(0.1, 0.5 * min(speeds_all)), 1.2 * max(speeds_all), 200)
        loc = root_locus(AeroelasticModel(params), U)
        for j in range(loc.frequencies_hz.shape[1]):
            ax_f.plot(U, loc.frequencies_hz[:, j], "-", color="0.6", lw=1,
                      label="model" if j == 0 else None)
            ax_z.plot(U, loc.damping_ratios[:, j], "-", color="0.6", lw=1)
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
    if math.isfinite(result.predicted_flutter_speed_mps):
        for ax in (ax_f, ax_z):
            ax.axvline(result.predicted_flutter_speed_mps, color="C3", ls="--", lw=1)
        ax_z.text(result.predicted_flutter_speed_mps, ax_z.get_ylim()[1], " predicted U_f",
                  color="C3", va="top", fontsize=8)
    ax_z.axhline(0, color="k", lw=0.5)
    ax_f.set_ylabel("frequency (Hz)")
    ax_z.set_ylabel("damping ratio (-)")
    ax_z.set_xlabel("airspeed U (m/s)")
    ax_f.legend(fontsize=7)
    ax_f.set_title("identified modes vs speed")
    fig.tight_layout()
    files["modes_png"] = str(out / "modes.png")
    fig.savefig(files["modes_png"], dpi=110)
    plt.close(fig)

    table = bifurcation_table(result)
    fig, (ax_a, ax_h) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    if params is not None:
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
    for sweep, marker in (("up", "o"), ("down", "v")):
        sel = [r for r in table if r["direction"] == sweep]
        ax_a.plot([r["speed_mps"] for r in sel], [r["alpha_amplitude_rad"] for r in sel], marker,
                  label=f"measured ({sweep})")
        ax_h.plot([r["speed_mps"] for r in sel], [r["h_amplitude_m"] for r in sel], marker)
    ax_a.set_ylabel("pitch amplitude (rad)")
    ax_h.set_ylabel("plunge amplitude (m)")
    ax_h.set_xlabel("airspeed U (m/s)")
    ax_a.legend(fontsize=7)
    ax_a.set_title("bifurcation diagram (half peak-to-peak)")
    fig.tight_layout()
    files["bifurcation_png"] = str(out / "bifurcation.png")
    fig.savefig(files["bifurcation_png"], dpi=110)
    plt.close(fig)
    return files


def write_rrd(session: Any, result: Any, path: Path) -> Path:
    """Log the signals (send_columns) and per-segment results to a Rerun .rrd file."""
    import rerun as rr

    rec = rr.RecordingStream("aeroelastic_twin_analyse")
    rec.save(str(path))
    for name, sig in session.signals().items():
        for key, values in sig.values.items():
            if len(sig) == 0:
                continue
            rec.send_columns(f"session/{name}/{key}", indexes=[rr.TimeColumn("time", duration=sig.t)],
                             columns=rr.Scalars.columns(scalars=values))
    for r in result.segments:
        rec.set_time("time", duration=r.segment.start_s)
        a = r.lco.get("alpha", {})
        if a.get("amplitude") is not None:
            rec.log("analysis/pitch_amplitude_rad", rr.Scalars(float(a["amplitude"])))
        if r.modes is not None:
            for j, (f, z) in enumerate(zip(r.modes.frequencies_hz, r.modes.damping_ratios)):
                rec.log(f"analysis/mode{j + 1}/frequency_hz", rr.Scalars(float(f)))
                rec.log(f"analysis/mode{j + 1}/damping", rr.Scalars(float(z)))
        rec.log("analysis/speed_mps", rr.Scalars(float(r.segment.speed_mps)))
    if math.isfinite(result.predicted_flutter_speed_mps):
        rec.log("analysis/predicted_flutter_speed_mps",
                rr.TextDocument(f"{result.predicted_flutter_speed_mps:.4f} m/s"), static=True)
    rec.flush()
    return path
