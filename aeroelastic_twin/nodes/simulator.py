"""``simulator`` node: the rig's sensors, live, from :class:`~aeroelastic_twin.rig.simulator.RigSimulator`.

A timer paces the simulation against the wall clock (times ``time_factor``), but the
samples themselves come from the step counter: at each tick every sample that is due is
computed and published with its exact stamp k / rate, so a late or skipped tick delays
samples and never drops them (rclpy timers skip and stall, DESIGN.md).

Topics (relative names, DATA_QOS): ``encoder/pitch``, ``plunge``, ``accelerometer/plunge``,
``tunnel/airspeed``; ``/clock`` when ``time_factor`` is not 1 or ``publish_clock`` is set.
Commands: ``tunnel/set_speed`` (std_msgs/Float64, m/s; NaN resumes the schedule) and
``disturbance/pluck`` (std_msgs/Float64, h0 in m). See docs/interfaces.md.
"""
from __future__ import annotations

import math
import time

from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    DATA_QOS,
    ParamSpec,
    SampleClock,
    accept,
    declare,
    guarded_main,
    parse_cli,
    refuse,
    run_node,
    stamp,
)
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.sensors import SensorConfig
from aeroelastic_twin.rig.simulator import RigSimulator, SampleBlock

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig config: a path or a file name in config/"),
    ParamSpec("time_factor", 1.0, "simulated seconds per wall-clock second (>1 faster than real time)",
              "1", (0.05, 20.0), read_only=False),
    ParamSpec("publish_clock", False, "publish /clock even at time_factor 1"),
    ParamSpec("stop_after_s", 0.0, "stop (exit 0) after this much simulated time; 0 runs forever",
              "s", (0.0, 1e6)),
    ParamSpec("wait_for_subscribers", 0, "before starting, wait until every sensor topic has "
              "this many subscribers (so that recorders miss nothing)", "", (0, 100)),
    ParamSpec("wait_settle_s", 1.0, "after the subscribers matched, wait this long before the "
              "first sample (discovery completes on the subscriber side a moment later)", "s",
              (0.0, 60.0)),
    ParamSpec("wait_timeout_s", 30.0, "give up waiting for subscribers after this long "
              "(then exit 1)", "s", (0.0, 3600.0)),
    ParamSpec("timer_period_s", 0.005, "pacing timer period", "s", (0.001, 0.1)),
    ParamSpec("schedule.speeds_mps", [8.0, 9.0, 10.0, 10.5, 11.0, 11.5],
              "tunnel speeds: dwells in turn, or breakpoints with schedule.times_s", "m/s"),
    ParamSpec("schedule.times_s", [], "breakpoint times of a piecewise-linear schedule "
              "(equal times make a step); empty: dwell/ramp steps", "s"),
    ParamSpec("schedule.dwell_s", 20.0, "dwell at each speed", "s", (0.01, 1e6)),
    ParamSpec("schedule.ramp_s", 1.0, "linear ramp between speeds", "s", (0.0, 1e6)),
    ParamSpec("plucks.times_s", [], "times of scheduled plucks", "s"),
    ParamSpec("plucks.h0_m", [], "plunge displacement of each scheduled pluck", "m"),
    ParamSpec("plucks.each_dwell_m", 0.0, "pluck with this h0 at the start of every dwell "
              "(0: off)", "m", (-0.1, 0.1)),
    ParamSpec("turbulence.intensity_mps", 0.02, "Dryden vertical gust standard deviation",
              "m/s", (0.0, 5.0)),
    ParamSpec("turbulence.length_m", 0.5, "Dryden length scale", "m", (0.001, 100.0)),
    ParamSpec("seed", 0, "seed of sensor noise and gust", "", (0, 2**31 - 1)),
    ParamSpec("sensors.encoder_rate_hz", 1000.0, "pitch encoder rate", "Hz", (20.0, 20000.0)),
    ParamSpec("sensors.accelerometer_rate_hz", 500.0, "accelerometer and plunge rate", "Hz",
              (1.0, 20000.0)),
    ParamSpec("sensors.encoder_counts_per_rev", 65536, "encoder resolution", "counts/rev",
              (1, 2**30)),
    ParamSpec("sensors.accel_noise_std", 0.02, "accelerometer white noise", "m/s^2", (0.0, 100.0)),
    ParamSpec("sensors.accel_bias", 0.0, "accelerometer bias", "m/s^2", (-100.0, 100.0)),
    ParamSpec("sensors.plunge_noise_std", 2e-5, "plunge transducer noise", "m", (0.0, 1.0)),
    ParamSpec("sensors.plunge_velocity_noise_std", 1e-3, "plunge velocity noise", "m/s", (0.0, 10.0)),
    ParamSpec("sensors.pitch_offset", 0.0, "encoder offset (the pitch_sensor_offset effect)",
              "rad", (-1.0, 1.0)),
)


def schedule_from_values(v: dict) -> SpeedSchedule:
    """The speed schedule described by the ``schedule.*`` parameters."""
    speeds = [float(x) for x in v["schedule.speeds_mps"]]
    times = [float(x) for x in v["schedule.times_s"]]
    if not speeds:
        raise ParameterError("schedule.speeds_mps is empty: give at least one speed (m/s).")
    if times:
        if len(times) != len(speeds):
            raise ParameterError(f"schedule.times_s has {len(times)} entries but schedule.speeds_mps "
                                 f"has {len(speeds)}: give one time (s) per speed (m/s).")
        return SpeedSchedule(tuple(times), tuple(speeds))
    return SpeedSchedule.steps(speeds, dwell=float(v["schedule.dwell_s"]), ramp=float(v["schedule.ramp_s"]))


def plucks_from_values(v: dict, schedule: SpeedSchedule) -> list[tuple[float, float]]:
    """Scheduled plucks (time s, h0 m) from the ``plucks.*`` parameters."""
    times, h0s = list(v["plucks.times_s"]), list(v["plucks.h0_m"])
    if len(times) != len(h0s):
        raise ParameterError(f"plucks.times_s has {len(times)} entries but plucks.h0_m has "
                             f"{len(h0s)}: give one h0 (m) per time (s).")
    out = [(float(t), float(h)) for t, h in zip(times, h0s)]
    each = float(v["plucks.each_dwell_m"])
    if each != 0.0:
        out += [(start, each) for _, start, _ in schedule.dwells()]
    return sorted(out)


def sensors_from_values(v: dict) -> SensorConfig:
    return SensorConfig(
        encoder_rate_hz=float(v["sensors.encoder_rate_hz"]),
        accelerometer_rate_hz=float(v["sensors.accelerometer_rate_hz"]),
        encoder_counts_per_rev=int(v["sensors.encoder_counts_per_rev"]),
        accel_noise_std=float(v["sensors.accel_noise_std"]),
        accel_bias=float(v["sensors.accel_bias"]),
        plunge_noise_std=float(v["sensors.plunge_noise_std"]),
        plunge_velocity_noise_std=float(v["sensors.plunge_velocity_noise_std"]),
        pitch_offset=float(v["sensors.pitch_offset"]),
    )


class SimulatorNode(Node):
    """The rig: publishes the sensor interface, paced by a timer, stamped by the counter."""

    def __init__(self) -> None:
        super().__init__("simulator")
        v = declare(self, SPECS)
        params = load_parameters(v["rig_config"])
        schedule = schedule_from_values(v)
        self.sim = RigSimulator(
            params, sensors_from_values(v), schedule,
            turbulence_intensity_mps=float(v["turbulence.intensity_mps"]),
            turbulence_length_m=float(v["turbulence.length_m"]),
            plucks=plucks_from_values(v, schedule), seed=int(v["seed"]),
        )
        rate = self.sim.rate
        self._stamps = SampleClock(rate)
        self._stop_k = (int(round(v["stop_after_s"] * rate)) if v["stop_after_s"] > 0 else None)
        self._time_factor = float(v["time_factor"])
        self._force_clock = bool(v["publish_clock"])
        self.finished = Future()
        self.exit_code = 0
        self.max_lag_s = 0.0  # worst lag of publishing behind the due time (wall s)
        self.published = 0

        self._pub_pitch = self.create_publisher(JointState, "encoder/pitch", DATA_QOS)
        self._pub_plunge = self.create_publisher(JointState, "plunge", DATA_QOS)
        self._pub_accel = self.create_publisher(Imu, "accelerometer/plunge", DATA_QOS)
        self._pub_speed = self.create_publisher(TwistStamped, "tunnel/airspeed", DATA_QOS)
        self._pub_clock = self.create_publisher(Clock, "/clock", CONTROL_QOS)
        self.create_subscription(Float64, "tunnel/set_speed", self._on_set_speed, CONTROL_QOS)
        self.create_subscription(Float64, "disturbance/pluck", self._on_pluck, CONTROL_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # Reused messages: only the numbers change per sample (cheaper than constructing).
        self._m_pitch = JointState(name=["pitch"])
        self._m_pitch.header.frame_id = "pitch_encoder"
        self._m_plunge = JointState(name=["plunge"])
        self._m_plunge.header.frame_id = "plunge_transducer"
        self._m_accel = Imu()
        self._m_accel.header.frame_id = "accelerometer"
        self._m_accel.orientation_covariance[0] = -1.0  # no orientation estimate (REP 145)
        self._m_speed = TwistStamped()
        self._m_speed.header.frame_id = "tunnel"
        self._m_clock = Clock()

        self._anchor_wall = time.monotonic()
        self._anchor_sim = 0.0
        self._wait_for = int(v["wait_for_subscribers"])
        self._wait_deadline = self._anchor_wall + float(v["wait_timeout_s"])
        self._started = self._wait_for == 0
        self._matched_at: float | None = None
        self._settle_s = float(v["wait_settle_s"])
        self.create_timer(float(v["timer_period_s"]), self._tick)
        self.get_logger().info(
            f"rig {params.name}: encoder {rate:g} Hz, accelerometer "
            f"{self.sim.sensors.accelerometer_rate_hz:g} Hz, time_factor {self._time_factor:g}, "
            f"schedule {schedule.duration:g} s"
        )

    @property
    def clock_enabled(self) -> bool:
        return self._force_clock or self._time_factor != 1.0

    # -- callbacks ------------------------------------------------------------------
    def _on_set_parameters(self, changes):
        for p in changes:
            if p.name == "time_factor":
                if not (isinstance(p.value, float) and math.isfinite(p.value) and p.value > 0):
                    return refuse(f"time_factor = {p.value!r}: must be a positive number.")
        for p in changes:
            if p.name == "time_factor":
                # Re-anchor so that the sample counter stays continuous.
                now = time.monotonic()
                self._anchor_sim += (now - self._anchor_wall) * self._time_factor
                self._anchor_wall = now
                self._time_factor = float(p.value)
        return accept()

    def _on_set_speed(self, msg: Float64) -> None:
        if math.isnan(msg.data):
            self.sim.set_speed(None)
            self.get_logger().info("tunnel speed: back to the schedule")
            return
        try:
            self.sim.set_speed(msg.data)
            self.get_logger().info(f"tunnel speed set to {msg.data:g} m/s")
        except ParameterError as exc:
            self.get_logger().warning(f"tunnel/set_speed refused: {exc}")

    def _on_pluck(self, msg: Float64) -> None:
        try:
            self.sim.pluck(msg.data)
            self.get_logger().info(f"pluck requested: h0 = {msg.data:g} m")
        except ParameterError as exc:
            self.get_logger().warning(f"disturbance/pluck refused: {exc}")

    def _tick(self) -> None:
        if self.finished.done():
            return
        now = time.monotonic()
        if not self._started:
            pubs = (self._pub_pitch, self._pub_plunge, self._pub_accel, self._pub_speed)
            if self._matched_at is None and all(
                    p.get_subscription_count() >= self._wait_for for p in pubs):
                self._matched_at = now
                self.get_logger().info(f"{self._wait_for} subscriber(s) matched")
            if self._matched_at is not None and now >= self._matched_at + self._settle_s:
                self._started = True
                self._anchor_wall, self._anchor_sim = now, 0.0
                self.get_logger().info("starting")
            elif self._matched_at is None and now > self._wait_deadline:
                self.get_logger().error(f"fewer than {self._wait_for} subscribers after "
                                        f"wait_timeout_s; giving up")
                self.exit_code = 1
                self.finished.set_result(False)
                return
            else:
                return
        sim_now = self._anchor_sim + (now - self._anchor_wall) * self._time_factor
        target = int(math.floor(sim_now * self.sim.rate)) + 1  # samples with t <= sim_now
        if self._stop_k is not None:
            target = min(target, self._stop_k)
        due = target - self.sim.k
        if due <= 0:
            return
        # How late the oldest due sample is (wall s): the pacing error of this tick.
        oldest_due_wall = self._anchor_wall + (self.sim.k / self.sim.rate - self._anchor_sim) / self._time_factor
        self.max_lag_s = max(self.max_lag_s, now - oldest_due_wall)
        block = self.sim.advance(due)
        self._publish(block)
        for k in block.plucks:
            self.get_logger().info(f"pluck applied at t = {k / self.sim.rate:.3f} s")
        if self._stop_k is not None and self.sim.k >= self._stop_k:
            self.get_logger().info(f"stop_after_s reached at t = {self.sim.time_s:.3f} s; "
                                   f"{self.published} messages published")
            self.finished.set_result(True)

    def _publish(self, b: SampleBlock) -> None:
        ns = self._stamps.ns
        m, pub = self._m_pitch, self._pub_pitch
        for k, p, v in zip(b.k.tolist(), b.pitch.tolist(), b.pitch_rate.tolist()):
            stamp(m.header.stamp, ns(k))
            m.position = [p]
            m.velocity = [v]
            pub.publish(m)
        m, pub = self._m_plunge, self._pub_plunge
        ma, puba = self._m_accel, self._pub_accel
        for k, h, hd, a in zip(b.accel_k.tolist(), b.plunge.tolist(), b.plunge_rate.tolist(),
                               b.accel.tolist()):
            t = ns(k)
            stamp(m.header.stamp, t)
            m.position = [h]
            m.velocity = [hd]
            pub.publish(m)
            stamp(ma.header.stamp, t)
            ma.linear_acceleration.z = a
            puba.publish(ma)
        m, pub = self._m_speed, self._pub_speed
        for k, u in zip(b.airspeed_k.tolist(), b.airspeed.tolist()):
            stamp(m.header.stamp, ns(k))
            m.twist.linear.x = u
            pub.publish(m)
        self.published += len(b) + 2 * b.accel_k.size + b.airspeed_k.size
        if self.clock_enabled and len(b):
            stamp(self._m_clock.clock, ns(int(b.k[-1])))
            self._pub_clock.publish(self._m_clock)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "simulator", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(SimulatorNode, argv))


if __name__ == "__main__":
    raise SystemExit(main())
