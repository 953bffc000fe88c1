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
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.jsonable import jsonable
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session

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
        from aeroelastic_twin.viz.plotting import plot_analysis

        files.update(plot_analysis(result, out, params))
    if args.rrd:
        from aeroelastic_twin.viz.rerun_io import write_analysis_rrd

        files["rrd"] = str(write_analysis_rrd(session, result, Path(args.rrd)))
    payload["files"] = files
    write_csv(result, out / "segments.csv")
    (out / "analysis.json").write_text(json.dumps(jsonable(payload), indent=2))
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


