"""Launch the live twin for ROS 2 users: the node set of ``aeroelastic-twin session``.

    ros2 launch aeroelastic_twin twin.launch.py

Starts estimator, rerun_logger and recorder, and the simulator, which waits until those
three subscribe to every sensor topic and then runs the session's default schedule (8, 9,
10, 10.5 m/s for 40 s each and 11.5 m/s for 60 s, 1 s ramps, a 3 mm pluck at every dwell
start, 0.01 m/s gust) at twice real time, and exits; stop the rest with Ctrl-C. Outputs go
to the current folder: bag_<YYYYmmdd_HHMMSS>/ (recorder) and twin_<YYYYmmdd_HHMMSS>.rrd.
The parameters are those the session writes (test/test_launch_file.py compares them);
give your own with a params file keyed ``/**/<node>:`` (see config/session.yaml).

``node_parameters`` is plain Python (no launch import), so that the test can run it.
"""
from __future__ import annotations

from datetime import datetime

#: The session's default schedule: (speed m/s, dwell s), ramps of RAMP_S s between dwells.
DWELLS = ((8.0, 40.0), (9.0, 40.0), (10.0, 40.0), (10.5, 40.0), (11.5, 60.0))
RAMP_S = 1.0
TIME_FACTOR = 2.0
PLUCK_M = 0.003
TURBULENCE_MPS = 0.01
SEED = 0
MIN_DWELL_S = 20.0
RIG_CONFIG = "abdelkefi2013.yaml"
#: Started first; the simulator waits for all of them.
LISTENERS = ("estimator", "rerun_logger", "recorder")


def schedule_breakpoints() -> tuple[list[float], list[float]]:
    """(times s, speeds m/s) of the dwell-ramp-dwell schedule: two breakpoints per dwell."""
    times, speeds, t = [], [], 0.0
    for i, (u, d) in enumerate(DWELLS):
        if i:
            t += RAMP_S
        times += [t, t + d]
        speeds += [u, u]
        t += d
    return times, speeds


def node_parameters(stamp: str | None = None) -> dict[str, dict]:
    """ROS parameters of each node, by executable name."""
    stamp = stamp or f"{datetime.now():%Y%m%d_%H%M%S}"
    times, speeds = schedule_breakpoints()
    return {
        "estimator": {"rig_config": RIG_CONFIG, "min_dwell_s": MIN_DWELL_S,
                      "time_factor": TIME_FACTOR},  # scales its freshness deadlines
        "rerun_logger": {"output": f"twin_{stamp}.rrd", "rig_config": RIG_CONFIG},
        "recorder": {"output": f"bag_{stamp}", "rig_config": RIG_CONFIG},
        "simulator": {
            "rig_config": RIG_CONFIG, "time_factor": TIME_FACTOR, "stop_after_s": times[-1],
            "wait_for_subscribers": len(LISTENERS), "schedule.times_s": times,
            "schedule.speeds_mps": speeds, "plucks.each_dwell_m": PLUCK_M,
            "turbulence.intensity_mps": TURBULENCE_MPS, "seed": SEED,
        },
    }


def generate_launch_description():
    from launch_ros.actions import Node

    from launch import LaunchDescription

    params = node_parameters()
    nodes = [Node(package="aeroelastic_twin", executable=name, name=name, output="screen",
                  parameters=[params[name]])
             for name in (*LISTENERS, "simulator")]
    return LaunchDescription(nodes)
