"""``aeroelastic-twin diagnose``: name the effect missing from a model, and prove the fix.

    aeroelastic-twin diagnose --measured BAG_OR_SUMMARY [--measured ...] --model CONFIG
                              --out DIR [--holdout U ...] [--windows N] [--no-plots] [--json]

``--measured`` is a rosbag2 folder (a recorded or imported session), a folder of bags
(every bag and summary in it), or a summary file (YAML or CSV: flutter speed and
frequency, LCO amplitudes per speed; see docs/discrepancy.md). Give several (or repeat
the flag) to combine a campaign into one experiment (e.g. the Bristol CBC imports).
The named effect is added and the residual diagnosed again, up to --steps times.
Verdicts: an effect's name, `none` (agrees within noise and every effect of a size that
matters would have shown), `undetermined` (agrees within noise, but the data could not
have shown some effect that matters: the reason names it and the experiment that would
tell) or `unexplained`. The detectability of every candidate is printed and in the JSON.
Writes the report folder (report.md, diagnosis.json, PNGs, updated_model.yaml).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from aeroelastic_twin.cli import print_json
from aeroelastic_twin.errors import ParameterError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "diagnose", help="find where model and measurement disagree and name the missing effect",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--measured", action="extend", nargs="+", required=True, metavar="BAG_OR_SUMMARY",
                   help="rosbag2 folders, folders of bags, summary YAML/CSV (several, repeatable)")
    p.add_argument("--steps", type=int, default=3, help="sequential discovery steps (default 3)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes for candidate fits (default 2)")
    p.add_argument("--model", required=True, metavar="CONFIG", help="baseline rig config (YAML or shipped name)")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder to create")
    p.add_argument("--holdout", type=float, nargs="*", metavar="U",
                   help="held-out speeds (m/s); default every other interior speed")
    p.add_argument("--windows", type=int, default=4, help="windows per segment (default 4)")
    p.add_argument("--controlled", choices=("auto", "yes", "no"), default="auto",
                   help="bags hold LCOs held by control-based continuation (auto: 'cbc' in the name)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--force", "--overwrite", dest="overwrite", action="store_true",
                   help="allow a non-empty --out folder (write over its files)")
    p.add_argument("--json", action="store_true", help="print the diagnosis as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.bags.campaign import load_campaign
    from aeroelastic_twin.discrepancy.diagnose import diagnose
    from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.viz.report import write_report

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file, not a folder")
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise FileExistsError(f"--out {out} exists and is not empty; add --force to write over it")
    for flag, v in (("--steps", args.steps), ("--jobs", args.jobs)):
        if not 1 <= v <= 16:
            raise ParameterError(f"{flag} = {v}: expected an integer in 1..16")
    base = load_parameters(args.model)
    exp = load_campaign(args.measured, args.controlled)
    settings = DiagnoseSettings(n_windows=args.windows, max_steps=args.steps, n_jobs=args.jobs,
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
        for i, st in enumerate(diag.steps[1:], start=2):
            ps = ", ".join(f"{e}.{k} = {v:.5g}" for e, p in st.parameters.items() for k, v in p.items())
            print(f"step {i}: {st.effect} ({ps}); gap {st.gap_before:.3g} -> {st.gap_after:.3g}")
        print(f"gap ({diag.score_set}, RMS z): {diag.gap_before:.3g} -> {diag.gap_after:.3g}")
        if diag.detectability:
            print("detectability (smallest change the data would have revealed, 3 sigma; the change that matters):")
            for d in diag.detectability:
                print(f"  {d.text()}")
        print(f"report: {Path(args.out) / 'report.md'}; updated model: {doc['updated_model']}")
    return 0
