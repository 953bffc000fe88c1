"""Per-sample cost of the live estimator's intake, against rclpy's deserialisation.

The estimator node handles every sensor message (4000 a second at time_factor 2) in its
callback: the stamp and value read from the CDR bytes (bags.cdr.FieldReader, raw
subscriptions) and the sample buffered through the glitch filter
(session.quality.StreamingChecker). Printed: microseconds per message of each step, and
the ratio to the baseline run in the same process, ``rclpy.serialization.deserialize_message``
of the same JointState bytes (what a subscription without ``raw=True`` pays before the
callback runs).

And, with ``--estimate`` (no ROS needed), the cost of one estimate of the core
(``OnlineEstimator.update``, and its ``_measured_amplitudes`` alone) in a steady LCO
(bristol_model1 at 1.06 U_f, RigSimulator, seed 5), clean and with 1 s of pitch samples
missing in the last lco_window_s (the amplitude then fitted across the hole), against
online.py as committed (git HEAD, bench_sensor_faults.head_online) in the same process; then
the cost per sample of the live stuck/spike masking (online._Masker) for blocks of 0.1-2 s.

    .venv/bin/python bench/bench_estimator_intake.py [messages]
    .venv/bin/python bench/bench_estimator_intake.py --estimate
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the nodes run (nodes/__init__.py): small matrices

import numpy as np  # noqa: E402


def per_message_us(fn, items) -> float:
    t0 = time.perf_counter()
    for x in items:
        fn(x)
    return 1e6 * (time.perf_counter() - t0) / len(items)


def estimate_cost() -> int:
    """Median ms of an estimate in a steady LCO, clean and with a pitch hole, new and HEAD."""
    from bench_sensor_faults import head_online

    from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
    from aeroelastic_twin.estimation.online import OnlineEstimator
    from aeroelastic_twin.physics.model import ALPHA
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters("bristol_model1.yaml")
    pred = LcoPredictor(params)
    z0 = pred.model.zero_state()
    z0[ALPHA] = 0.1
    sim = RigSimulator(params, schedule=SpeedSchedule.constant(round(1.06 * pred.flutter_speed_mps, 2), 70.0),
                       turbulence_intensity_mps=0.01, seed=5, initial_state=z0)
    sim.run(40.0)
    b = sim.run(30.0)
    hole = (b.t >= b.t[0] + 21.0) & (b.t < b.t[0] + 22.0)
    print("one estimate of the live core in a steady LCO (bristol_model1, 1.06 U_f), median of 8 (ms)")
    print("  case                  | update(): new  HEAD  ratio | _measured_amplitudes: new  HEAD  ratio"
          "  (ratio to HEAD's clean)")
    base = None
    for case, keep in (("clean", np.ones(b.t.size, bool)), ("1 s pitch hole in 8 s", ~hole)):
        cores = {"new": OnlineEstimator(params), "HEAD": head_online().OnlineEstimator(params)}
        ms = {k: ([], []) for k in cores}
        for t0 in np.arange(b.t[0], b.t[-1], 0.5):
            for name, est in cores.items():
                for t, v, add in ((b.t[keep], b.pitch[keep], est.add_pitch), (b.accel_t, b.plunge, est.add_plunge),
                                  (b.airspeed_t, b.airspeed, est.add_speed)):
                    sel = (t >= t0) & (t < t0 + 0.5)
                    add(t[sel], v[sel])
                timed = t0 - b.t[0] >= 21.5  # the hole in the last lco_window_s from here on
                c0 = time.perf_counter()
                e = est.update(float(t0 + 0.5))
                if e is not None and timed:
                    ms[name][0].append(1e3 * (time.perf_counter() - c0))
                    c0 = time.perf_counter()
                    est._measured_amplitudes()
                    ms[name][1].append(1e3 * (time.perf_counter() - c0))
        (un, mn), (uo, mo) = [[float(np.median(x)) for x in ms[k]] for k in ("new", "HEAD")]
        base = base or (uo, mo)  # HEAD gives no amplitude with a hole, at once: the clean window is the cost
        print(f"  {case:<21} | {un:13.0f} {uo:5.0f} {un / base[0]:6.2f} | {mn:25.0f} {mo:5.0f} {mn / base[1]:6.2f}")
    masker_cost(b)
    return 0


def masker_cost(b) -> None:
    """Microseconds per sample of the live stuck/spike masking (online._Masker: the rules of
    ``analyse`` on the waiting samples and MASK_CONTEXT_S before them), the 1 kHz pitch of ``b``
    handed over in blocks of 0.1-2 s (the node hands the core what came since its last update)."""
    from aeroelastic_twin.estimation.online import _Masker

    print("live stuck/spike masking (online._Masker.release), 1 kHz pitch, us per sample (median of 5 passes)")
    for block_s in (0.1, 0.5, 1.0, 2.0):
        runs = []
        for _ in range(5):
            m, total = _Masker(), 0.0
            for t0 in np.arange(b.t[0], b.t[-1], block_s):
                sel = (b.t >= t0) & (b.t < t0 + block_s)
                m.push(b.t[sel], b.pitch[sel])
                c0 = time.perf_counter()
                m.release()
                total += time.perf_counter() - c0
            runs.append(1e6 * total / b.t.size)
        print(f"  blocks of {block_s:3.1f} s: {float(np.median(runs)):6.2f} us/sample")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--estimate"]:
        return estimate_cost()
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from aeroelastic_twin.bags import bagio, cdr
    from aeroelastic_twin.nodes.estimator import _Buffer
    from aeroelastic_twin.session.quality import StreamingChecker

    n = int(argv[0]) if argv else 20000
    t = np.arange(n) * 1e-3
    alpha = 0.01 * np.sin(2 * np.pi * 2.5 * t)
    msgs = bagio.jointstate_cdr(t, "pitch", alpha, np.gradient(alpha, t), frame_id="aeroelastic_rig")
    baseline = per_message_us(lambda d: deserialize_message(d, JointState), msgs)
    reader = cdr.FieldReader("sensor_msgs/msg/JointState", "position")
    read = per_message_us(reader.read, msgs)
    buf = _Buffer(StreamingChecker(min_width=0.5))
    samples = list(zip(t.tolist(), alpha.tolist()))
    add = per_message_us(lambda s: buf.add(*s), samples)
    print(f"estimator intake, {n} JointState messages (1 kHz pitch)")
    print(f"  baseline rclpy deserialize_message   {baseline:7.2f} us/message")
    print(f"  FieldReader.read (stamp + value)     {read:7.2f} us/message  ({baseline / read:.1f}x faster)")
    print(f"  _Buffer.add with StreamingChecker    {add:7.2f} us/message  ({add / baseline:.2f} of the baseline)")
    print(f"  intake at time_factor 2 (4000 msg/s): {4000 * (read + add) * 1e-4:.1f} % of a core "
          f"(deserialising alone: {4000 * baseline * 1e-4:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
