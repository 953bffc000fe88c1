"""``aeroelastic-twin analyse BAG``: offline analysis of a recorded session.

Splits the session into constant-speed segments; per segment, modal frequencies and
damping (SSI-cov) or LCO amplitude, RMS, mean and frequency; the flutter speed predicted
as speed rises; the LCO onset speed (up and down sweeps apart). Writes, into ``--out``
(default ``<BAG>_analysis``): analysis.json, segments.csv, modes.png (damping and
frequency vs speed) and bifurcation.png (measured, with the model's when there is a rig
model); ``--rrd FILE`` also logs the session and results to a Rerun recording.

The rig model (model-based flutter margin, mode guidance, the model's curves) is the one
the bag carries (written by ``simulate`` and the live ``session``: custom_data
aeroelastic_twin.rig), else none; ``--config RIG.yaml`` overrides it. analysis.json says
which was used (``rig_model``: source bag, config or none, name, and why there is none).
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
    p.add_argument("bag", nargs="+", help="rosbag2 folder (ours, ros2 bag record, or import-mat); several "
                   "bags, a folder of bags or summaries: the campaign's bifurcation diagram")
    p.add_argument("--config", help="rig YAML of the model to compare with (path or shipped name); "
                   "default: the rig stored in the bag, if any")
    p.add_argument("--namespace", default="", help="namespace of the sensor topics")
    p.add_argument("--out", help="output folder (created; default <BAG>_analysis)")
    p.add_argument("--rrd", help="also write a Rerun .rrd recording here")
    p.add_argument("--settle", type=float, default=None, metavar="S",
                   help="seconds skipped at the start of each segment (default 5)")
    p.add_argument("--min-segment", type=float, default=None, metavar="S",
                   help="shortest constant-speed segment analysed (s, default 6)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-rule", action="append", default=[], metavar="RULE",
                   help="turn a data-quality rule off: nan, wrap, stuck, rail, spike (docs/bags.md)")
    p.add_argument("--json", action="store_true", help="print the JSON result")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import warnings

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.bags.campaign import is_bag
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.jsonable import jsonable
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session

    if len(args.bag) > 1 or not is_bag(Path(args.bag[0])):
        from aeroelastic_twin.commands._campaign import run_campaign

        return run_campaign(args)
    settings = AnalysisSettings(**{k: v for k, v in (("settle_s", args.settle),
                                                       ("min_segment_s", args.min_segment))
                                   if v is not None})
    bag = Path(args.bag[0])
    params, rig_model, rig_note = choose_rig(bag, args.config)
    out = Path(args.out) if args.out else bag.with_name(bag.name + "_analysis")
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file, not a folder")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise FileExistsError(f"--out {out} exists and is not empty; add --force to write over it")
    if args.rrd and Path(args.rrd).exists() and not args.force:
        raise FileExistsError(f"--rrd {args.rrd} exists already; add --force to write over it")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", bagio.BagWarning)
        session = bagio.read_session(bag, namespace=args.namespace)
    warned = [str(w.message) for w in caught] + ([rig_model["reason"]] if rig_model.get("unreadable") else [])
    for w in warned:
        print(f"aeroelastic-twin analyse: warning: {w}", file=sys.stderr)
    from aeroelastic_twin.session.quality import QualityRules

    result = analyse_session(session, settings, params=params,
                             quality_rules=QualityRules.without(args.no_rule), rig_note=rig_note)
    for note in result.notes:  # masked samples, offsets, short records: on stderr too
        if note.startswith("data quality: "):
            print(f"aeroelastic-twin analyse: warning: {note}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    payload = result.to_dict()
    payload["warnings"] = warned
    payload["rig_model"] = rig_model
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
        print(f"rig model: {rig_note}")
    return 0


def choose_rig(bag: Path, config: str | None) -> tuple[Any, dict[str, Any], str]:
    """The rig model of an analysis: ``--config`` if given, else the one the bag carries.

    Returns (RigParameters or None, the JSON ``rig_model`` record, a short note for the
    model-based method's reason). A bag's unreadable rig is reported (``unreadable`` and
    ``reason``), never raised: the analysis goes on without the model.
    """
    from aeroelastic_twin.bags.bagio import bag_rig

    stored, why = bag_rig(bag)
    if config:
        from aeroelastic_twin.physics.parameters import load_parameters

        params = load_parameters(config)
        record = {"source": "config", "name": params.name, "config": str(config)}
        note = f"from --config {config} ({params.name})"
        if stored is not None:
            record["overrides_bag"] = stored.name
            note += ("; the bag carries the same rig" if stored == params
                     else f", overriding the bag's ({stored.name})")
        elif why:
            record["bag_reason"] = why
        return params, record, note
    if stored is not None:
        return stored, {"source": "bag", "name": stored.name}, f"from the bag ({stored.name})"
    if why:
        return None, {"source": "none", "name": "", "unreadable": True, "reason": why}, why
    why = "none given (analyse --config RIG.yaml) and none stored in the bag"
    return None, {"source": "none", "name": "", "reason": why}, why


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
    lines += prediction_lines(result)
    return "\n".join(lines)


def prediction_lines(result: Any) -> list[str]:
    """The fused prediction, each method with its band and why it was (not) used, and
    the bifurcation forecast, one line each."""
    f = getattr(result, "fused", None)
    out = []
    if f is not None:
        if math.isfinite(f.flutter_speed_mps):
            out.append(f"  fused: {f.flutter_speed_mps:.3f} m/s (95 % {f.low_mps:.3f}-{f.high_mps:.3f}), "
                       f"above the highest speed flown stable, {f.highest_stable_speed_mps:.3f} m/s")
        else:
            out.append(f"  no prediction: {f.reason}")
        for m in f.methods:
            band = (f" (95 % {m.low_mps:.3f}-{m.high_mps:.3f})" if math.isfinite(m.low_mps)
                    and math.isfinite(m.high_mps) else "")
            value = f"{m.flutter_speed_mps:.3f} m/s{band}" if math.isfinite(m.flutter_speed_mps) else "-"
            out.append(f"  {m.method}: {value}, {'used' if m.used else 'not used'}: {m.reason}")
        out += [f"  warning: {w}" for w in f.warnings]
    fc = getattr(result, "forecast", None)
    if fc is not None:
        out.append(f"bifurcation forecast: {fc.criticality} (confidence {fc.confidence:.2f}): {fc.reason}")
    return out


def write_csv(result: Any, path: Path) -> None:
    from aeroelastic_twin.session.analysis import CSV_COLUMNS, csv_rows

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(csv_rows(result))


