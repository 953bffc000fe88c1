"""Diagnosis of the flutter mode's shape as a model-update reading (docs/estimation.md,
"The flutter mode's shape").

``fisher``: the Fisher information of the readings the update gets on abdelkefi2013
(flutter-mode poles at 5 speeds 0.5-0.85 U_f, stds 30 % of the decay rate and 0.2 % of the
frequency; prior model_margin.DEFAULT_PRIOR_REL_STD), with and without the mode's shape
alpha / h (stds per dwell as given): the posterior std of U_f and of each parameter.

``readings``: the shape readings of campaign sessions (bench_campaign.simulate_session,
analyse_session with the config as prior) against the hidden rig's mode at the reading's
speed, with the pitch springs' stiffness shift at the reading's amplitude
(mode_shape.pitch_stiffness_shift) or without (``--no-correction``); errors and z-scores
with the fusion's floors (FusionSettings.model_shape_floors).

    python bench/bench_mode_shape.py fisher
    python bench/bench_mode_shape.py readings [--first-seed 0] [--sessions 40] [--rig abdelkefi2013]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

NAMES = ("c_a", "c_h", "k_a0", "k_h")


def _jac(params, fun, h=1e-4):
    """d fun / d log(theta) by central differences, one column per parameter."""
    cols = []
    for n in NAMES:
        up = np.asarray(fun(params.replace(**{n: getattr(params, n) * math.exp(h)})))
        dn = np.asarray(fun(params.replace(**{n: getattr(params, n) * math.exp(-h)})))
        cols.append((up - dn) / (2 * h))
    return np.array(cols).T


def fisher() -> None:
    from aeroelastic_twin.estimation.mode_shape import model_shape
    from aeroelastic_twin.estimation.model_margin import DEFAULT_PRIOR_REL_STD
    from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    p = load_parameters("abdelkefi2013.yaml").replace(effects={})
    prior = np.log1p(np.array([DEFAULT_PRIOR_REL_STD[n] for n in NAMES]))
    U_f = flutter_speed(AeroelasticModel(p)).flutter_speed_mps

    def pole(q, U):
        lam = oscillatory_eigenvalues(np.linalg.eigvals(AeroelasticModel(q).state_matrix(U)))[0]
        return lam[np.argmin(np.abs(lam.imag))]

    g = _jac(p, lambda q: [math.log(flutter_speed(AeroelasticModel(q)).flutter_speed_mps)])[0]
    print("d ln U_f / d log theta:", dict(zip(NAMES, g.round(3))))
    rows_p, rows_s = [], []
    for U in np.linspace(0.5, 0.85, 5) * U_f:
        lam = pole(p, U)
        Jp = _jac(p, lambda q: [pole(q, U).real, pole(q, U).imag])
        rows_p.append(Jp / np.array([[0.3 * abs(lam.real)], [0.002 * abs(lam.imag)]]))
        Js = _jac(p, lambda q: [math.log(abs(model_shape(AeroelasticModel(q), U, lam)[0])),
                                float(np.angle(model_shape(AeroelasticModel(q), U, lam)[0]))])
        rows_s.append(Js)
        print(f"U {U:6.2f} m/s: d ln|r| {Js[0].round(3)}, d arg r {Js[1].round(3)} rad")
    Wp = np.vstack(rows_p)
    for label, sl, sp in (("poles only", None, None), ("+ shape 1 %, 0.01 rad", 0.01, 0.01),
                          ("+ |r| alone 1 %", 0.01, 1e3), ("+ arg r alone 0.01 rad", 1e3, 0.01),
                          ("+ shape 2 %, 0.02 rad", 0.02, 0.02)):
        A = Wp.T @ Wp + np.diag(prior ** -2.0)
        if sl is not None:
            Ws = np.vstack([J / np.array([[sl], [sp]]) for J in rows_s])
            A = A + Ws.T @ Ws
        C = np.linalg.inv(A)
        print(f"{label:24s}: U_f std {100 * math.sqrt(g @ C @ g):.2f} %, posterior std of log theta "
              f"{dict(zip(NAMES, np.sqrt(np.diag(C)).round(3)))}")


def readings(first: int, n: int, rig: str | None, correct: bool) -> None:
    import bench_campaign as bc

    from aeroelastic_twin.estimation.fusion import FusionSettings
    from aeroelastic_twin.estimation.mode_shape import model_shape, pitch_stiffness_shift
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.session.analysis import analyse_session

    fl, fp = FusionSettings().model_shape_floors
    err, z = [], []
    for seed in range(first, first + n):
        spec = bc.draw_spec(seed)
        if rig and not spec["rig"].startswith(rig):
            continue
        session, prior, U_f, _speeds = bc.simulate_session(spec)
        _p, truth, _u = bc.hidden_rig(spec)
        res = analyse_session(session, params=prior, show_progress=False)
        for r in res.segments:
            m = r.modes
            if m is None or not getattr(m, "shape_readings", ()):
                continue
            k = int(np.argmin(m.decay_rates))  # the flutter mode: least damped
            g = m.shape_readings[k] if k < len(m.shape_readings) else None
            if g is None:
                continue
            u = float(m.pole_speeds_mps[k]) if getattr(m, "pole_speeds_mps", np.zeros(0)).size > k \
                else r.segment.speed_mps
            dk = pitch_stiffness_shift(truth, g.pitch_amplitude2_rad2) if correct else 0.0
            rt, _ = model_shape(AeroelasticModel(truth.replace(k_a0=truth.k_a0 + dk)), u, m.eigenvalues[k])
            e = (math.log(abs(g.ratio / rt)), float(np.angle(g.ratio / rt)))
            err.append(e)
            z.append((e[0] / math.hypot(g.log_std, fl), e[1] / math.hypot(g.phase_std, fp)))
            amp = 1e3 * math.sqrt(g.pitch_amplitude2_rad2)
            print(f"seed {seed:4d} {spec['rig'][:10]} U/U_f {u / U_f:.2f} A {amp:5.1f} mrad: "
                  f"ln|r| {100 * e[0]:+6.2f} % (z {z[-1][0]:+5.1f}), arg r {1e3 * e[1]:+7.1f} mrad "
                  f"(z {z[-1][1]:+5.1f})", flush=True)
    if not err:
        print("no readings")
        return
    E, Z = np.array(err), np.array(z)
    rms = lambda x: float(np.sqrt(np.mean(x ** 2)))  # noqa: E731
    print(f"{len(E)} readings: ln|r| error mean {100 * E[:, 0].mean():+.2f} % rms {100 * rms(E[:, 0]):.2f} %, "
          f"z rms {rms(Z[:, 0]):.2f}, |z| > 2 {np.mean(np.abs(Z[:, 0]) > 2):.0%}; arg r mean "
          f"{1e3 * E[:, 1].mean():+.1f} rms {1e3 * rms(E[:, 1]):.1f} mrad, z rms {rms(Z[:, 1]):.2f}, "
          f"|z| > 2 {np.mean(np.abs(Z[:, 1]) > 2):.0%}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("fisher", "readings"))
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--sessions", type=int, default=40)
    ap.add_argument("--rig", choices=("abdelkefi2013", "bristol_model1"))
    ap.add_argument("--no-correction", action="store_true", help="truth without the springs' stiffness shift")
    a = ap.parse_args(argv)
    if a.what == "fisher":
        fisher()
    else:
        readings(a.first_seed, a.sessions, a.rig, not a.no_correction)
    return 0


if __name__ == "__main__":
    sys.exit(main())
