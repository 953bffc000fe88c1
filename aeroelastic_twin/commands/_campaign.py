"""``aeroelastic-twin analyse BAG BAG ...`` (or a folder of bags): a campaign's bifurcation diagram.

Reached from ``analyse`` when it is given several bags, a folder of bags, or summaries
(bags.campaign). Writes into ``--out`` (default ``<first>_campaign``): campaign.json
(one point per record: speed, branch, amplitudes, frequency, source; and the Hopf speed
from the unstable branch when at least 3 unstable records exist) and bifurcation.png.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def run_campaign(args: argparse.Namespace) -> int:
    from aeroelastic_twin.bags.campaign import load_campaign
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.discrepancy.bifurcation import hopf_from_unstable_branch, measured_bifurcation
    from aeroelastic_twin.errors import DataError
    from aeroelastic_twin.jsonable import jsonable

    first = Path(args.bag[0])
    out = Path(args.out) if args.out else first.with_name(first.name + "_campaign")
    if out.exists() and any(out.iterdir()) and not getattr(args, "force", False):
        raise FileExistsError(f"--out {out} exists and is not empty; add --force to write over it")
    exp = load_campaign(args.bag)
    points = measured_bifurcation(exp)
    hopf, hopf_note = None, ""
    for signal in ("h", "alpha"):
        try:
            hopf = hopf_from_unstable_branch(points, signal)
            break
        except DataError as exc:
            hopf_note = str(exc)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": str(out / "campaign.json")}
    if not args.no_plots:
        from aeroelastic_twin.viz.report import plot_measured_bifurcation

        png = plot_measured_bifurcation(points, hopf, out / "bifurcation.png")
        if png is not None:
            files["bifurcation"] = str(png)
    doc = {"experiment": exp.name, "records": len(points), "points": [p.to_dict() for p in points],
           "hopf_from_unstable_branch": hopf.to_dict() if hopf else None,
           "hopf_note": "" if hopf else hopf_note, "files": files}
    (out / "campaign.json").write_text(json.dumps(jsonable(doc), indent=2))
    if args.json:
        print_json(doc)
        return 0
    print(f"{len(points)} records; results in {out}")
    for p in points:
        print(f"  {p.speed_mps:7.3f} m/s {p.branch:>8}: plunge {p.plunge_amplitude_m:.4g} m, pitch "
              f"{p.pitch_amplitude_rad:.4g} rad, {p.frequency_hz:.3f} Hz  ({p.source})")
    if hopf:
        print(f"Hopf speed from the unstable branch (A^2 linear in U, {hopf.n_points} points, {hopf.signal}): "
              f"{hopf.hopf_speed_mps:.3f} +- {hopf.sigma_mps:.2f} m/s")
    else:
        print(f"Hopf speed: not estimated ({hopf_note})")
    return 0 if points and all(math.isfinite(p.speed_mps) for p in points) else 1
