"""``aeroelastic-twin analyse BAG BAG ...`` (or a folder of bags): a campaign's bifurcation diagram.

Reached from ``analyse`` when it is given several bags, a folder of bags, or summaries
(bags.campaign). Writes into ``--out`` (default ``<first>_campaign``): campaign.json
(one point per record: speed, branch, amplitudes, frequency, source; and the Hopf speed
from the unstable branch when at least 3 unstable records exist) and bifurcation.png.
The diagram is the measurement alone; ``rig_models`` lists per bag the rig it carries
(or ``--config``'s, which overrides them), as ``analyse`` of that bag would use it, and a
warning names bags whose rigs differ or cannot be read.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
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
    rigs, rig_warnings = campaign_rigs(args.bag, getattr(args, "config", None))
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
           "hopf_note": "" if hopf else hopf_note, "rig_models": rigs, "rig_warnings": rig_warnings,
           "files": files}
    (out / "campaign.json").write_text(json.dumps(jsonable(doc), indent=2))
    for w in rig_warnings:
        print(f"aeroelastic-twin analyse: warning: {w}", file=sys.stderr)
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


def campaign_rigs(paths: list[str], config: str | None) -> tuple[list[dict], list[str]]:
    """Per bag of the campaign, the ``rig_model`` record ``analyse`` of it would use
    (commands.analyse.choose_rig), and warnings: unreadable rigs, bags with different rigs."""
    from aeroelastic_twin.bags.campaign import expand, is_bag
    from aeroelastic_twin.commands.analyse import choose_rig

    rigs, warnings, seen = [], [], {}
    for p in expand(paths):
        if not is_bag(p):
            continue
        params, record, _note = choose_rig(p, config)
        rigs.append({"bag": p.name, **record})
        if record.get("unreadable"):
            warnings.append(record["reason"])
        if params is not None and record["source"] == "bag":
            # keyed by the full parameter set: two rigs of one name may differ
            key = json.dumps(params.to_dict(), sort_keys=True)
            seen.setdefault(key, (params.name, []))[1].append(p.name)
    if len(seen) > 1:
        warnings.append("the bags carry different rigs: " + "; ".join(
            f"{name} in {', '.join(names)}" for name, names in seen.values()))
    return rigs, warnings
