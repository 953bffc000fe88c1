"""A simulated session straight into a rosbag2, faster than real time.

The same rig simulator and sensor models as the simulator node; blocks of samples are
encoded in bulk and written interleaved by time. Time base (docs/bags.md): header stamps
are ``start_time_ns`` + simulation time, log times equal the stamps, and every message
carries the live rig's frame_id, so players and viewers that use log time (ros2 bag play,
Foxglove) and tools that use stamps see the same session. The rig parameters go into the
bag's custom_data (bagio.RIG_KEY), so ``analyse`` finds the model without ``--config``.
"""
from __future__ import annotations

import math
from pathlib import Path

BLOCK_S = 20.0


def simulate_to_bag(params, schedule, out: Path, *, turbulence: float = 0.0,
                    turbulence_length: float = 0.5, seed: int = 0,
                    plucks: list[tuple[float, float]] = (), storage: str = "mcap",
                    clock: bool = False, namespace: str = "", sensors=None,
                    show_progress: bool | None = None, start_time_ns: int | None = None) -> dict:
    """Simulate ``schedule`` and write the bag ``out``; returns a summary dict.

    ``start_time_ns``: the real time of the session's start (ns since 1970-01-01 UTC);
    default now, rounded down to the second. The bag carries ``params`` (bagio.bag_rig).
    """
    import time

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.interface import ACCEL, FRAME_ID, JOINT_NAMES, PITCH, PLUNGE, SPEED
    from aeroelastic_twin.progress import progress
    from aeroelastic_twin.rig.sensors import SensorConfig
    from aeroelastic_twin.rig.simulator import RigSimulator

    sensors = sensors or SensorConfig()
    sim = RigSimulator(params, sensors, schedule, turbulence_intensity_mps=turbulence,
                       turbulence_length_m=turbulence_length, plucks=plucks, seed=seed)
    duration = float(schedule.duration)
    n_total = int(round(duration * sensors.encoder_rate_hz))
    block = int(round(BLOCK_S * sensors.encoder_rate_hz))
    t0 = int(start_time_ns) if start_time_ns is not None else time.time_ns() // 10**9 * 10**9
    wall = time.perf_counter()
    with bagio.BagWriter(out, storage=storage, namespace=namespace, rig=params) as bag:
        starts = range(0, n_total, block)
        for k0 in progress(starts, "simulating", total=len(starts), enabled=show_progress):
            b = sim.advance(min(block, n_total - k0))
            series = {
                PITCH: (bagio.stamps_ns(b.t, t0), bagio.jointstate_cdr(
                    b.t, JOINT_NAMES[PITCH], b.pitch, b.pitch_rate, FRAME_ID, t0)),
                ACCEL: (bagio.stamps_ns(b.accel_t, t0), bagio.imu_cdr(
                    b.accel_t, b.accel, FRAME_ID, t0)),
                PLUNGE: (bagio.stamps_ns(b.accel_t, t0), bagio.jointstate_cdr(
                    b.accel_t, JOINT_NAMES[PLUNGE], b.plunge, b.plunge_rate, FRAME_ID, t0)),
                SPEED: (bagio.stamps_ns(b.airspeed_t, t0), bagio.twist_stamped_cdr(
                    b.airspeed_t, b.airspeed, FRAME_ID, t0)),
            }
            if clock:
                series["/clock"] = (bagio.stamps_ns(b.t, t0), bagio.clock_cdr(b.t, t0))
            bag.write_interleaved(series)
        count = bag.message_count
    wall = time.perf_counter() - wall
    return {"bag": str(out), "duration_s": duration, "messages": count,
            "wall_time_s": wall, "real_time_factor": duration / wall if wall > 0 else math.inf,
            "storage": storage, "start_time_ns": t0, "config": getattr(params, "name", ""),
            "encoder_rate_hz": sensors.encoder_rate_hz,
            "accelerometer_rate_hz": sensors.accelerometer_rate_hz}
