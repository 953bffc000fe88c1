"""Per-sample cost of the live estimator's intake, against rclpy's deserialisation.

The estimator node handles every sensor message (4000 a second at time_factor 2) in its
callback: the stamp and value read from the CDR bytes (bags.cdr.FieldReader, raw
subscriptions) and the sample buffered through the glitch filter
(session.quality.StreamingChecker). Printed: microseconds per message of each step, and
the ratio to the baseline run in the same process, ``rclpy.serialization.deserialize_message``
of the same JointState bytes (what a subscription without ``raw=True`` pays before the
callback runs).

    .venv/bin/python bench/bench_estimator_intake.py [messages]
"""
from __future__ import annotations

import sys
import time

import numpy as np


def per_message_us(fn, items) -> float:
    t0 = time.perf_counter()
    for x in items:
        fn(x)
    return 1e6 * (time.perf_counter() - t0) / len(items)


def main(argv: list[str]) -> int:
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
