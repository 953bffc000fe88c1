"""``aeroelastic-twin diagnose``: name the effect missing from a model, and prove the fix.

    aeroelastic-twin diagnose --measured BAG_OR_SUMMARY [--measured ...] --model CONFIG
                              --out DIR [--holdout U ...] [--windows N] [--no-plots] [--json]

``--measured`` is a rosbag2 folder (a recorded or imported session), or a summary file
(YAML or CSV: flutter speed and frequency, LCO amplitudes per speed; see
docs/discrepancy.md). Give it several times to combine sessions (e.g. the Bristol CBC
imports). Writes the report folder (report.md, diagnosis.json, PNGs, updated_model.yaml).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from aeroelastic_twin.cli import print_json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "diagnose", help="find where model and measurement disagree and name the missing effect",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--measured", action="append", required=True, metavar="BAG_OR_SUMMARY",
                   help="rosbag2 folder or summary YAML/CSV (repeatable)")
    p.add_argument("--model", required=True, metavar="CONFIG", help="baseline rig config (YAML or shipped name)")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder to create")
    p.add_argument("--holdout", type=float, nargs="*", metavar="U",
                   help="held-out speeds (m/s); default every other interior speed")
    p.add_argument("--windows", type=int, default=4, help="windows per segment (default 4)")
    p.add_argument("--controlled", choices=("auto", "yes", "no"), default="auto",
                   help="bags hold LCOs held by control-based continuation (auto: 'cbc' in the name)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--overwrite", action="store_true", help="allow a non-empty --out folder")
    p.add_argument("--json", action="store_true", help="print the diagnosis as JSON")
    p.set_defaults(func=run)


def load_measured(path: str, controlled: str = "auto"):
    """A MeasuredExperiment from a bag folder or a summary file."""
    from aeroelastic_twin.discrepancy.features import experiment_from_session, load_summary

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"measured data {p} not found.")
    if p.is_file() and p.suffix.lower() in (".yaml", ".yml", ".csv"):
        return load_summary(p)
    from aeroelastic_twin.bags.bagio import read_session

    session = read_session(p, require=("pitch", "airspeed"))
    ctl = None if controlled == "auto" else controlled == "yes"
    return experiment_from_session(session, controlled=ctl, name=p.name)


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.discrepancy.features import merge_experiments
    from aeroelastic_twin.discrepancy.workflow import DiagnoseSettings, diagnose
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.viz.report import write_report

    base = load_parameters(args.model)
    exp = merge_experiments([load_measured(m, args.controlled) for m in args.measured])
    settings = DiagnoseSettings(n_windows=args.windows,
                                holdout_speeds=None if args.holdout is None else tuple(args.holdout))
    diag = diagnose(base, exp, settings)
    doc = write_report(diag, exp, args.out, plots=not args.no_plots, overwrite=args.overwrite)
    if args.json:
        print_json(doc)
    else:
        print(f"missing effect: {diag.missing_effect}")
        for eff, ps in diag.parameters.items():
            for k, v in ps.items():
                u = diag.uncertainty.get(eff, {}).get(k, float("nan"))
                print(f"  {eff}.{k} = {v:.5g} +- {u:.2g}")
        print(f"gap (held-out, RMS z): {diag.gap_before:.3g} -> {diag.gap_after:.3g}")
        print(f"report: {Path(args.out) / 'report.md'}; updated model: {doc['updated_model']}")
    return 0
