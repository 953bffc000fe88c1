"""``aeroelastic-twin normal-form``: Hopf normal form at the flutter point (criticality,
small-LCO amplitudes, offsets and frequencies near U_f)."""
from __future__ import annotations

import argparse

from aeroelastic_twin.cli import print_json, speed
from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


def register(subparsers) -> None:
    p = subparsers.add_parser("normal-form", help="Hopf normal form: criticality and LCO amplitudes near flutter",
                              description=__doc__)
    p.add_argument("--config", required=True, help="rig parameter YAML (path or shipped name)")
    p.add_argument("--speeds", type=speed, nargs="+", metavar="U",
                   help="speeds (m/s, > 0) for LCO predictions (default: a few around U_f on the LCO side)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    model = AeroelasticModel(load_parameters(args.config))
    nf = hopf_normal_form(model)
    U_f = nf.flutter_speed_mps
    if args.speeds:
        speeds = args.speeds
    else:
        side = 1.0 if nf.criticality == "supercritical" else -1.0
        speeds = [U_f * (1 + side * r) for r in (0.005, 0.01, 0.02, 0.05)]
    preds = nf.predict(speeds)
    out = nf.to_dict()
    out["lco"] = [p.to_dict() for p in preds]
    if args.json:
        print_json(out)
        return 0
    print(f"flutter speed {U_f:.4f} m/s at {nf.flutter_frequency_hz:.4f} Hz: {nf.criticality} "
          f"(first Lyapunov coefficient {nf.first_lyapunov_coefficient:.4g})")
    print(f"{'U m/s':>9} {'pitch amp rad':>14} {'pitch rms rad':>14} {'plunge amp m':>13} "
          f"{'plunge rms m':>13} {'pitch mean':>11} {'freq Hz':>8}")
    for p in preds:
        print(f"{p.speed_mps:9.4f} {p.pitch_amplitude_rad:14.6g} {p.pitch_rms_rad:14.6g} "
              f"{p.plunge_amplitude_m:13.6g} {p.plunge_rms_m:13.6g} {p.pitch_mean_rad:11.4g} "
              f"{p.frequency_hz:8.4f}")
    return 0
