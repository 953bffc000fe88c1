"""Benchmark: bag writing, bulk reading and analysis of a long simulated session.

Generates a session (default one hour at the default sensor rates: about 7.2 million
messages) with ``simulate``'s code path, then times ``read_session`` (bulk CDR decoding)
and ``analyse_session`` and prints messages per second, against a baseline measured in
the same process: rosbags deserialising messages one by one; and the writing speed of
``BagWriter`` against rosbags' and the ``mcap`` library's writers on the same messages.

    PYTHONPATH=. python bench/bench_bags.py [--minutes 60] [--keep DIR]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from aeroelastic_twin.bags import bagio
from aeroelastic_twin.bags.simulated import simulate_to_bag
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.session.analysis import analyse_session


def write_rates(bag: Path, n: int = 200_000) -> None:
    """Writing speed of BagWriter (MCAP written in bulk to the spec) on the first ``n``
    messages of ``bag``, against, in the same process, rosbags' Writer (the engine of the
    previous BagWriter) and the ``mcap`` library's Writer (one message at a time)."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter
    from rosbags.rosbag2 import StoragePlugin, Writer

    msgs = []
    for item in bagio.iter_raw(bag):
        msgs.append(item)
        if len(msgs) >= n:
            break
    topics = {topic: msgtype for topic, msgtype, _ts, _d in msgs}
    out = Path(tempfile.mkdtemp())

    def ours() -> None:
        with bagio.BagWriter(out / "ours") as w:
            for topic, msgtype in topics.items():
                w.add_topic(topic, msgtype)
            stamps = {t: [] for t in topics}
            datas = {t: [] for t in topics}
            for topic, _m, ts, data in msgs:
                stamps[topic].append(ts)
                datas[topic].append(data)
            w.write_interleaved({t: (np.array(stamps[t]), datas[t]) for t in topics})

    def rosbags_writer() -> None:
        w = Writer(out / "rosbags", version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        conns = {t: w.add_connection(t, m, typestore=bagio.typestore()) for t, m in topics.items()}
        for topic, _m, ts, data in msgs:
            w.write(conns[topic], ts, data)
        w.close()

    def mcap_writer() -> None:
        with open(out / "lib.mcap", "wb") as fh:
            w = McapWriter(fh, compression=CompressionType.NONE)
            w.start(profile="ros2")
            ids = {t: w.register_channel(t, "cdr", w.register_schema(m, "ros2msg", b"")) for t, m in topics.items()}
            for topic, _m, ts, data in msgs:
                w.add_message(ids[topic], ts, data, ts)
            w.finish()

    rates: dict[str, float] = {}
    writers = [("BagWriter", ours), ("rosbags Writer", rosbags_writer), ("mcap Writer", mcap_writer)]
    for k in range(3):  # rotated order, best of three: the load of other processes varies
        for name, fn in writers[k:] + writers[:k]:
            out.mkdir(exist_ok=True)
            t = time.perf_counter()
            fn()
            rates[name] = max(rates.get(name, 0.0), len(msgs) / (time.perf_counter() - t))
            shutil.rmtree(out, ignore_errors=True)
    print("write " + ", ".join(f"{k}: {v:,.0f} msg/s" for k, v in rates.items())
          + f"; BagWriter is {rates['BagWriter'] / rates['rosbags Writer']:.2f}x rosbags', "
          f"{rates['BagWriter'] / rates['mcap Writer']:.2f}x mcap's")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--keep", help="write the bag here and keep it")
    args = ap.parse_args()
    params = load_parameters("abdelkefi2013.yaml")
    dwell = 60.0
    n = max(2, int(round(args.minutes * 60 / dwell)))
    speeds = np.concatenate([np.linspace(8.0, 10.6, n // 2), np.linspace(10.6, 8.0, n - n // 2)])
    schedule = SpeedSchedule.steps(list(speeds), dwell, 0.0)
    plucks = [(start, 0.002) for _u, start, _e in schedule.dwells()]
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp()) / "long"
    try:
        t = time.perf_counter()
        summary = simulate_to_bag(params, schedule, tmp, plucks=plucks, turbulence=0.0)
        w = time.perf_counter() - t
        count = summary["messages"]
        print(f"simulate+write: {count} messages, {summary['duration_s']:.0f} s simulated in {w:.1f} s "
              f"({count / w:,.0f} msg/s, {summary['duration_s'] / w:.0f}x real time)")

        t = time.perf_counter()
        session = bagio.read_session(tmp)
        r = time.perf_counter() - t
        print(f"read_session:   {session.message_count} messages in {r:.2f} s ({session.message_count / r:,.0f} msg/s)")

        # baseline: rosbags, one deserialisation per message, on the first 200k messages
        store = bagio.typestore()
        k, t = 0, time.perf_counter()
        for topic, msgtype, _ts, data in bagio.iter_raw(tmp):
            store.deserialize_cdr(data, msgtype)
            k += 1
            if k >= 200_000:
                break
        b = time.perf_counter() - t
        print(f"baseline (rosbags iterate + deserialize_cdr): {k / b:,.0f} msg/s; "
              f"bulk read is {session.message_count / r / (k / b):.1f}x faster")

        write_rates(tmp)

        t = time.perf_counter()
        result = analyse_session(session, params=params)
        a = time.perf_counter() - t
        print(f"analyse_session: {len(result.segments)} segments in {a:.1f} s "
              f"({session.message_count / a:,.0f} msg/s)")
        print(f"read + analyse: {r + a:.1f} s for {session.message_count} messages "
              f"({session.message_count / (r + a):,.0f} msg/s); target < 120 s for one hour")
        print(f"predicted flutter speed {result.predicted_flutter_speed_mps:.3f} m/s "
              f"(model {result.model.get('flutter_speed_mps', float('nan')):.3f} m/s)")
    finally:
        if not args.keep:
            shutil.rmtree(tmp.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
