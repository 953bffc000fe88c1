"""``aeroelastic-twin flutter``: linear flutter and divergence speeds of a rig config."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from aeroelastic_twin.cli import output_dir, speed, speed_range
from aeroelastic_twin.errors import NoFlutterError, SolverError
from aeroelastic_twin.physics.flutter import flutter_speed, root_locus
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("flutter", help="linear flutter speed and frequency (eigenvalues of B(U))",
                       description="Linear flutter analysis: the speed at which an aeroelastic "
                                   "mode's damping crosses zero, its frequency, and divergence.")
    p.add_argument("--config", required=True, help="rig YAML (path or a shipped name, e.g. abdelkefi2013.yaml)")
    p.add_argument("--aero", choices=["quasi-steady", "unsteady", "both"], default=None,
                   help="aerodynamic model (default: the config's)")
    p.add_argument("--speed-range", nargs=2, type=speed, metavar=("LO", "HI"), default=(0.05, 100.0),
                   help="speeds searched, m/s, 0 < LO < HI (default 0.05 100)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--plot", metavar="DIR", help="write root_locus.png and damping.png (both models) into DIR")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    lo, hi = speed_range("--speed-range", *args.speed_range)
    plot_dir = output_dir(args.plot, "--plot", PLOTS, args.force) if args.plot else None
    params = load_parameters(args.config)
    try:
        return _run(args, params, lo, hi, plot_dir)
    except np.linalg.LinAlgError as exc:  # e.g. k_h = 1e308: B(U) overflows to inf
        raise SolverError(f"--config {args.config}: the eigenvalue solve failed ({exc}) for "
                          f"--speed-range {lo:g} {hi:g} m/s; check that the config's stiffness, "
                          "mass and damping and the speeds are finite and physical") from exc


#: Files written into --plot DIR.
PLOTS = ("root_locus.png", "damping.png")


def _run(args: argparse.Namespace, params, lo: float, hi: float, plot_dir: Path | None) -> int:
    from aeroelastic_twin.cli import print_json

    aeros = ["quasi-steady", "unsteady"] if args.aero == "both" else [args.aero or params.aero]
    results = {}
    for aero in aeros:
        model = AeroelasticModel(params.replace(aero=aero))
        try:
            results[aero] = flutter_speed(model, U_min=lo, U_max=hi)
        except NoFlutterError as exc:
            results[aero] = exc
    plots = {}
    if plot_dir is not None:
        from aeroelastic_twin.viz.plotting import plot_damping, plot_root_locus, speeds_for_plot

        out = plot_dir
        found = {a: r for a, r in results.items() if not isinstance(r, Exception)}
        speeds = speeds_for_plot(list(found.values()))
        loci = []
        for aero in ("quasi-steady", "unsteady"):  # the paper's figures show both models
            model = AeroelasticModel(params.replace(aero=aero))
            res = found.get(aero)
            if res is None:
                try:
                    res = flutter_speed(model, U_min=lo, U_max=hi)
                except NoFlutterError:
                    res = None
            loci.append((aero, root_locus(model, speeds), res))
        plots = {"root_locus": str(plot_root_locus(loci, out / "root_locus.png")),
                 "damping": str(plot_damping(loci, out / "damping.png"))}
    payload = []
    for aero, r in results.items():
        if isinstance(r, Exception):
            payload.append({"aero": aero, "flutter_speed_mps": None, "flutter_frequency_hz": None,
                            "divergence_speed_mps": None, "note": str(r)})
        else:
            payload.append(r.to_dict())
    if args.json:
        doc = dict(payload[0]) if len(payload) == 1 else {"results": payload}
        doc["config"] = str(args.config)
        if plots:
            doc["plots"] = plots
        print_json(doc)
    else:
        for d in payload:
            if d["flutter_speed_mps"] is None:
                print(f"{d['aero']:>13}: no flutter ({d['note']})")
            else:
                div = d["divergence_speed_mps"]
                print(f"{d['aero']:>13}: flutter at {d['flutter_speed_mps']:.4f} m/s, "
                      f"{d['flutter_frequency_hz']:.3f} Hz ({d['flutter_mode']} mode); divergence: "
                      f"{'none in range' if div is None else f'{div:.3f} m/s'}")
        for name, path in plots.items():
            print(f"wrote {path}")
    return 0
