"""``aeroelastic-twin bifurcation``: LCO amplitude versus speed, by continuation of periodic
orbits from the Hopf point or by time-integration sweeps up and down in speed."""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from aeroelastic_twin.cli import number, output_file, print_json, speed, speed_range
from aeroelastic_twin.errors import ConfigFileError, ParameterError
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters

#: Largest harmonic count the continuation accepts (nonlinear.continuation checks the same).
MAX_HARMONICS = 64


def register(subparsers) -> None:
    p = subparsers.add_parser("bifurcation", help="LCO branch versus speed (continuation or sweep)",
                              description=__doc__)
    p.add_argument("--config", required=True, help="rig parameter YAML (path or shipped name)")
    p.add_argument("--method", choices=("continuation", "sweep"), default="continuation")
    p.add_argument("--speed-range", type=speed, nargs=2, metavar=("LO", "HI"), required=True,
                   help="speed range (m/s, 0 < LO < HI)")
    p.add_argument("--points", type=number(ge=3, integer=True), default=100,
                   help="branch points (continuation) or speeds per direction (sweep), >= 3")
    p.add_argument("--harmonics", type=number(ge=1, le=MAX_HARMONICS, integer=True), default=10,
                   help=f"Fourier harmonics (continuation), 1 to {MAX_HARMONICS}")
    p.add_argument("--dwell", type=number("s", gt=0), default=60.0, help="seconds per speed (sweep), > 0")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--csv", metavar="F", help="write the branch as CSV")
    p.add_argument("--plot", metavar="F", help="write a PNG plot")
    p.add_argument("--measured", metavar="SUMMARY",
                   help="YAML or CSV of measured LCOs to overlay (speed_mps, plunge_amplitude_m, "
                        "pitch_amplitude_rad optional, branch stable/unstable)")
    p.set_defaults(func=run)


def load_measured(path: str | Path) -> list[dict]:
    """Measured LCO summary: list of {speed_mps, plunge_amplitude_m, pitch_amplitude_rad?, branch}."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"measured summary {str(path)!r} not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigFileError(f"--measured {path}: not a text file (byte {exc.object[exc.start]:#04x} "
                              f"at offset {exc.start} is not UTF-8)") from exc
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigFileError(f"{path}: not valid YAML ({exc})") from exc
        rows = (data.get("lco") or data.get("points")) if isinstance(data, dict) else data
    if not isinstance(rows, list) or not rows:
        raise ConfigFileError(f"{path}: expected a non-empty list of points (key 'lco' or 'points').")
    out = []
    for i, r in enumerate(rows):
        try:
            pt = {"speed_mps": float(r["speed_mps"]), "plunge_amplitude_m": float(r["plunge_amplitude_m"]),
                  "branch": str(r.get("branch", "stable")).strip()}
            pa = r.get("pitch_amplitude_rad")
            pt["pitch_amplitude_rad"] = float(pa) if pa not in (None, "") else None
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigFileError(f"{path}: point {i} needs numeric speed_mps and plunge_amplitude_m ({exc}).") from exc
        if pt["branch"] not in ("stable", "unstable"):
            raise ConfigFileError(f"{path}: point {i} branch = {pt['branch']!r}; expected stable or unstable.")
        out.append(pt)
    return out


def run(args: argparse.Namespace) -> int:
    lo, hi = speed_range("--speed-range", *args.speed_range)
    csv_path = output_file(args.csv, "--csv", args.force) if args.csv else None
    plot_path = output_file(args.plot, "--plot", args.force) if args.plot else None
    model = AeroelasticModel(load_parameters(args.config))
    measured = load_measured(args.measured) if args.measured else None
    if args.method == "continuation":
        from aeroelastic_twin.nonlinear.continuation import continue_lco

        br = continue_lco(model, (lo, hi), points=args.points, harmonics=args.harmonics)
        out = br.to_dict()
        points = br.points
    else:
        from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
        from aeroelastic_twin.nonlinear.sweep import sweep

        speeds = np.linspace(lo, hi, args.points)
        res = sweep(model, speeds, dwell=args.dwell, window=min(10.0, args.dwell / 2))
        fl = flutter_speed(model)
        try:
            crit = hopf_normal_form(model, fl.flutter_speed_mps).criticality
        except ParameterError:
            crit = None
        points = res.points
        out = {"hopf_speed_mps": fl.flutter_speed_mps, "criticality": crit, "fold_speed_mps": None,
               "branch": [dict(p.to_dict(), sweep="up") for p in res.up]
               + [dict(p.to_dict(), sweep="down") for p in res.down]}
    if measured is not None:
        out["measured"] = measured
        out["measured_comparison"] = _compare(points, measured)
    if csv_path is not None:
        keys = ["speed_mps", "plunge_amplitude_m", "pitch_amplitude_rad", "frequency_hz", "stable"]
        with open(csv_path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys)
            for p in out["branch"]:
                w.writerow([p[k] for k in keys])
    if plot_path is not None:
        from aeroelastic_twin.viz.plotting import plot_branch

        plot_branch(points, plot_path, measured=measured,
                    title=f"{model.params.name}: {args.method}")
    if args.json:
        print_json(out)
    else:
        fold = out["fold_speed_mps"]
        print(f"Hopf {out['hopf_speed_mps']:.4f} m/s, {out['criticality']}, fold "
              f"{'none' if fold is None else f'{fold:.4f} m/s'}; {len(out['branch'])} points")
        for c in out.get("measured_comparison", []):
            print(f"  measured {c['branch']:8s} U = {c['speed_mps']:.2f} m/s: heave {c['measured_m']:.4f} m, "
                  f"model {c['model_m']:.4f} m ({c['error_percent']:+.1f} %)")
    return 0


def _compare(points, measured: list[dict]) -> list[dict]:
    """Model plunge amplitude on the matching branch (stable/unstable) at each measured speed,
    linearly interpolated between branch points."""
    out = []
    for m in measured:
        want = m["branch"] == "stable"
        cand = []
        for a, b in zip(points[:-1], points[1:]):
            if a.stable == want and b.stable == want and np.isfinite(a.plunge_amplitude_m + b.plunge_amplitude_m) and \
                    min(a.speed_mps, b.speed_mps) <= m["speed_mps"] <= max(a.speed_mps, b.speed_mps) and \
                    a.speed_mps != b.speed_mps:
                f = (m["speed_mps"] - a.speed_mps) / (b.speed_mps - a.speed_mps)
                cand.append(a.plunge_amplitude_m + f * (b.plunge_amplitude_m - a.plunge_amplitude_m))
        model_m = max(cand) if (cand and want) else (min(cand) if cand else float("nan"))
        err = 100 * (model_m / m["plunge_amplitude_m"] - 1) if cand else float("nan")
        out.append({"speed_mps": m["speed_mps"], "branch": m["branch"], "measured_m": m["plunge_amplitude_m"],
                    "model_m": model_m, "error_percent": err})
    return out
