"""``simulator`` node: the rig's sensors, live, from :class:`~aeroelastic_twin.rig.simulator.RigSimulator`.

Locked to wall time (times ``time_factor``): every ``timer_period_s`` the node computes
every sample that is due by now and publishes them in one batch, each with its exact stamp
k / rate, so a late tick delays samples and never drops them. Pacing is the node's
``pace()`` hook, called from the spin loop of :func:`~aeroelastic_twin.nodes.ros_common.run_node`
between EventsExecutor waits (an rclpy timer on the Python executors cost about 30 % of a
core at 200 Hz, measured). A node that fell further behind than ``max_catchup_s`` (e.g.
after SIGSTOP) computes the older samples without publishing them, counts them as dropped
and publishes the newest ``max_catchup_s`` in catch-up batches. Lag, drops and CPU are on
``/diagnostics`` (status ``aeroelastic_twin: simulator``), see docs/interfaces.md.

Topics (relative names, DATA_QOS): ``encoder/pitch``, ``plunge``, ``accelerometer/plunge``,
``tunnel/airspeed``; ``/clock`` when ``time_factor`` is not 1 or ``publish_clock`` is set.
Commands: ``tunnel/set_speed`` (std_msgs/Float64, m/s in [0, max_speed_mps]; NaN resumes
the schedule) and ``disturbance/pluck`` (std_msgs/Float64, h0 in m, |h0| <= 0.1 m). A bad
command is refused with a log line; no message can end the node.
"""
from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from aeroelastic_twin import interface
from aeroelastic_twin.errors import ParameterError, SolverError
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
    wait_for_acks,
)
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.sensors import SensorConfig
from aeroelastic_twin.rig.simulator import RigSimulator, SampleBlock

#: Largest plunge pluck accepted on disturbance/pluck (m): the rig's plunge travel.
MAX_PLUCK_M = 0.1
#: Largest batch published in one pace() call (s of samples), so that commands and
#: parameter requests are served between the batches of a catch-up.
MAX_BATCH_S = 0.1
#: Name of the simulator's status on /diagnostics.
DIAG_NAME = "aeroelastic_twin: simulator"

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig model: a path, or a file name in the "
              "package's config/ folder"),
    ParamSpec("time_factor", 1.0, "simulated seconds per wall-clock second (>1 faster than "
              "real time)", "1", (0.05, 20.0), read_only=False),
    ParamSpec("publish_clock", False, "publish /clock (the newest sample's stamp) even at "
              "time_factor 1, for nodes with use_sim_time"),
    ParamSpec("stop_after_s", 0.0, "stop (exit 0) after this much simulated time; 0 runs forever",
              "s", (0.0, 1e6)),
    ParamSpec("wait_for_subscribers", 0, "before starting, wait until every sensor topic has "
              "this many subscribers (so that recorders miss nothing)", "subscribers", (0, 100)),
    ParamSpec("wait_settle_s", 1.0, "after the subscribers matched, wait this long before the "
              "first sample (discovery completes on the subscriber side a moment later)", "s",
              (0.0, 60.0)),
    ParamSpec("wait_timeout_s", 30.0, "give up waiting for subscribers after this long "
              "(then exit 1)", "s", (0.0, 3600.0)),
    ParamSpec("timer_period_s", 0.02, "pacing period (wall time): the samples due are published "
              "in one batch this often; shorter lowers latency and costs CPU", "s", (0.001, 0.1)),
    ParamSpec("max_catchup_s", 5.0, "most wall time of samples published in catch-up after a "
              "stall (in 0.1 s batches; subscribers queue 10 s); older due samples are computed "
              "but dropped (counted on /diagnostics)", "s", (0.01, 60.0)),
    ParamSpec("lag_warn_s", 0.05, "/diagnostics turns WARN when a sample is published later "
              "than this after its due wall time", "s", (0.001, 10.0)),
    ParamSpec("diagnostics_period_s", 1.0, "publish /diagnostics this often (wall time)", "s",
              (0.05, 60.0)),
    ParamSpec("max_speed_mps", 50.0, "highest tunnel speed accepted from the schedule and from "
              "tunnel/set_speed", "m/s", (0.1, 500.0)),
    ParamSpec("schedule.speeds_mps", [8.0, 9.0, 10.0, 10.5, 11.0, 11.5],
              "tunnel speeds: dwells in turn, or breakpoints with schedule.times_s", "m/s",
              (0.0, 500.0)),
    ParamSpec("schedule.times_s", [], "breakpoint times of a piecewise-linear schedule "
              "(equal times make a step); empty: dwell/ramp steps", "s", (0.0, 1e7)),
    ParamSpec("schedule.dwell_s", 20.0, "dwell at each speed", "s", (0.01, 1e6)),
    ParamSpec("schedule.ramp_s", 1.0, "linear ramp between speeds", "s", (0.0, 1e6)),
    ParamSpec("plucks.times_s", [], "times of scheduled plucks", "s", (0.0, 1e7)),
    ParamSpec("plucks.h0_m", [], "plunge displacement of each scheduled pluck", "m",
              (-MAX_PLUCK_M, MAX_PLUCK_M)),
    ParamSpec("plucks.each_dwell_m", 0.0, "pluck with this h0 at the start of every dwell "
              "(0: off)", "m", (-MAX_PLUCK_M, MAX_PLUCK_M)),
    ParamSpec("turbulence.intensity_mps", 0.02, "Dryden vertical gust standard deviation",
              "m/s", (0.0, 5.0)),
    ParamSpec("turbulence.length_m", 0.5, "Dryden length scale", "m", (0.001, 100.0)),
    ParamSpec("seed", 0, "seed of sensor noise and gust (same seed, same data)", "1",
              (0, 2**31 - 1)),
    ParamSpec("sensors.encoder_rate_hz", 1000.0, "pitch encoder rate; an integer multiple of "
              "20 Hz and of the accelerometer rate", "Hz", (20.0, 20000.0)),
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


class PacingStats:
    """Lag and drop counters of the pacing loop, per diagnostics window and overall."""

    def __init__(self) -> None:
        self.lag_s = 0.0  # worst lateness in the current window (wall s)
        self.lag_max_s = 0.0
        self.dropped = 0
        self.dropped_window = 0
        self.diverged_window = 0
        self.published = 0  # messages

    def saw_lag(self, lag_s: float) -> None:
        self.lag_s = max(self.lag_s, lag_s)
        self.lag_max_s = max(self.lag_max_s, lag_s)

    def new_window(self) -> None:
        self.lag_s = 0.0
        self.dropped_window = 0
        self.diverged_window = 0


class SimulatorNode(Node):
    """The rig: publishes the sensor interface in wall-clock batches, stamped by the counter."""

    def __init__(self) -> None:
        super().__init__("simulator")
        v = declare(self, SPECS)
        params = load_parameters(v["rig_config"])
        schedule = schedule_from_values(v)
        self._max_speed = float(v["max_speed_mps"])
        if max(schedule.speeds) > self._max_speed:
            raise ParameterError(f"schedule.speeds_mps has {max(schedule.speeds):g} m/s: must be "
                                 f"<= max_speed_mps = {self._max_speed:g} m/s.")
        self.sim = RigSimulator(
            params, sensors_from_values(v), schedule,
            turbulence_intensity_mps=float(v["turbulence.intensity_mps"]),
            turbulence_length_m=float(v["turbulence.length_m"]),
            plucks=plucks_from_values(v, schedule), seed=int(v["seed"]),
        )
        self._warm_up(params, sensors_from_values(v), schedule.speeds[0])
        rate = self.sim.rate
        self._stamps = SampleClock(rate)
        step = Fraction(10**9) / Fraction(rate).limit_denominator(10**6)
        self._step_ns = int(step) if step.denominator == 1 else None  # ns per sample, if whole
        self._stop_k = (int(round(v["stop_after_s"] * rate)) if v["stop_after_s"] > 0 else None)
        self._time_factor = float(v["time_factor"])
        self._force_clock = bool(v["publish_clock"])
        self._period = float(v["timer_period_s"])
        self._max_catchup_s = float(v["max_catchup_s"])
        self._lag_warn_s = float(v["lag_warn_s"])
        self._diag_period = float(v["diagnostics_period_s"])
        self.finished = Future()
        self.exit_code = 0
        self.stats = PacingStats()

        self._pub_pitch = self.create_publisher(JointState, interface.PITCH, DATA_QOS)
        self._pub_plunge = self.create_publisher(JointState, interface.PLUNGE, DATA_QOS)
        self._pub_accel = self.create_publisher(Imu, interface.ACCEL, DATA_QOS)
        self._pub_speed = self.create_publisher(TwistStamped, interface.SPEED, DATA_QOS)
        self._pub_clock = self.create_publisher(Clock, interface.CLOCK, CONTROL_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS, CONTROL_QOS)
        self.create_subscription(Float64, interface.SET_SPEED, self._on_set_speed, CONTROL_QOS)
        self.create_subscription(Float64, interface.PLUCK, self._on_pluck, CONTROL_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._make_messages()

        now = time.monotonic()
        self._anchor_wall, self._anchor_sim = now, 0.0
        self._wait_for = int(v["wait_for_subscribers"])
        self._wait_deadline = now + float(v["wait_timeout_s"])
        self._started = self._wait_for == 0
        self._matched_at: float | None = None
        self._settle_s = float(v["wait_settle_s"])
        self._next_diag = now + self._diag_period
        self._cpu_mark = (now, time.process_time())
        self.get_logger().info(
            f"rig {params.name}: encoder {rate:g} Hz, accelerometer "
            f"{self.sim.sensors.accelerometer_rate_hz:g} Hz, time_factor {self._time_factor:g}, "
            f"schedule {schedule.duration:g} s, batches every {self._period * 1e3:g} ms"
        )

    @staticmethod
    def _warm_up(params, sensors: SensorConfig, speed: float) -> None:
        """Run a throwaway copy for a few samples, so that the integrator's one-off set-up
        (kernel compile or load, about 1 s) happens before the wall clock is anchored."""
        RigSimulator(params, sensors, SpeedSchedule.constant(speed, 1.0)).advance(20)

    def _make_messages(self) -> None:
        """Preallocated messages: only stamps and numbers change per sample."""
        frame = interface.FRAME_ID
        # one joint each; position and velocity are updated in place (array 'd' of length 1)
        self._m_pitch = JointState(name=[interface.JOINT_NAMES[interface.PITCH]], position=[0.0],
                                   velocity=[0.0])
        self._m_plunge = JointState(name=[interface.JOINT_NAMES[interface.PLUNGE]], position=[0.0],
                                    velocity=[0.0])
        self._m_accel = Imu()
        # REP 145: -1 in element 0 marks a quantity the sensor does not measure.
        self._m_accel.orientation_covariance[0] = -1.0
        self._m_accel.angular_velocity_covariance[0] = -1.0
        self._m_speed = TwistStamped()
        for m in (self._m_pitch, self._m_plunge, self._m_accel, self._m_speed):
            m.header.frame_id = frame
        self._m_clock = Clock()

    @property
    def clock_enabled(self) -> bool:
        return self._force_clock or self._time_factor != 1.0

    @property
    def published(self) -> int:
        return self.stats.published

    # -- commands and parameters ------------------------------------------------------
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
        u = msg.data
        if math.isnan(u):
            self.sim.set_speed(None)
            self.get_logger().info("tunnel/set_speed: back to the schedule")
        elif not (math.isfinite(u) and 0.0 <= u <= self._max_speed):
            self.get_logger().warning(f"tunnel/set_speed refused: {u!r} m/s is outside "
                                      f"[0, {self._max_speed:g}] m/s (max_speed_mps); NaN resumes "
                                      f"the schedule")
        else:
            self.sim.set_speed(u)
            self.get_logger().info(f"tunnel speed set to {u:g} m/s")

    def _on_pluck(self, msg: Float64) -> None:
        h0 = msg.data
        if not (math.isfinite(h0) and abs(h0) <= MAX_PLUCK_M):
            self.get_logger().warning(f"disturbance/pluck refused: h0 = {h0!r} m is outside "
                                      f"[-{MAX_PLUCK_M:g}, {MAX_PLUCK_M:g}] m")
            return
        self.sim.pluck(h0)
        self.get_logger().info(f"pluck requested: h0 = {h0:g} m")

    # -- pacing -----------------------------------------------------------------------
    def pace(self) -> float:
        """Publish the samples due by now; return the wall s until the next call (run_node)."""
        if self.finished.done():
            return 0.1
        now = time.monotonic()
        if now >= self._next_diag:
            self._publish_diagnostics(now)
        if not self._started:
            self._wait_for_start(now)
            return self._period
        behind = self._publish_due(now)
        return 0.0 if behind else self._period

    def _wait_for_start(self, now: float) -> None:
        pubs = (self._pub_pitch, self._pub_plunge, self._pub_accel, self._pub_speed)
        if self._matched_at is None and all(p.get_subscription_count() >= self._wait_for for p in pubs):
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

    def _due_wall(self, k: int) -> float:
        """Wall time (monotonic s) at which sample k is due."""
        return self._anchor_wall + (k / self.sim.rate - self._anchor_sim) / self._time_factor

    def _publish_due(self, now: float) -> bool:
        """Publish one batch of due samples; True if more are due (a catch-up continues)."""
        rate = self.sim.rate
        sim_now = self._anchor_sim + (now - self._anchor_wall) * self._time_factor
        target = int(math.floor(sim_now * rate)) + 1  # samples with t <= sim_now
        if self._stop_k is not None:
            target = min(target, self._stop_k)
        due = target - self.sim.k
        if due <= 0:
            return False
        keep = max(1, int(self._max_catchup_s * self._time_factor * rate))
        if due > keep:
            self._drop(due - keep)
            due = keep
        batch = min(due, max(1, int(MAX_BATCH_S * rate)))
        self.stats.saw_lag(now - self._due_wall(self.sim.k))
        try:
            block = self.sim.advance(batch)
        except SolverError as exc:
            self._diverged(exc)
            return False
        self._publish(block)
        for k in block.plucks:
            self.get_logger().info(f"pluck applied at t = {k / rate:.3f} s")
        if self._stop_k is not None and self.sim.k >= self._stop_k:
            self.get_logger().info(f"stop_after_s reached at t = {self.sim.time_s:.3f} s; "
                                   f"{self.stats.published} messages published, "
                                   f"{self.stats.dropped} samples dropped")
            self._publish_diagnostics(time.monotonic())
            self.finished.set_result(True)
            return False
        return batch < due

    def _drop(self, n: int) -> None:
        """Compute n overdue samples without publishing them (the physics stays continuous)."""
        try:
            self.sim.advance(n)
        except SolverError as exc:
            self._diverged(exc)
            return
        self.stats.dropped += n
        self.stats.dropped_window += n
        self.get_logger().warning(f"{n} samples ({n / self.sim.rate:.3f} s) dropped: more than "
                                  f"max_catchup_s = {self._max_catchup_s:g} s behind wall time")

    def _diverged(self, exc: Exception) -> None:
        """The integration blew up: report it, restart from rest at the scheduled speed."""
        self.stats.diverged_window += 1
        self.sim.reset_state()
        self.sim.set_speed(None)
        self.get_logger().error(f"simulation diverged at t = {self.sim.time_s:.3f} s ({exc}); "
                                f"state reset to rest, speed back to the schedule")

    def _sec_nsec(self, k: np.ndarray) -> tuple[list[int], list[int]]:
        """Stamps of samples k as (sec, nanosec) lists, exactly SampleClock's integer ns."""
        if self._step_ns is not None:  # an integer ns step (1000 Hz: 1 ms): int64 is exact
            t = k.astype(np.int64) * self._step_ns
        else:
            t = np.array([self._stamps.ns(int(x)) for x in k.tolist()], dtype=np.int64)
        sec, nsec = np.divmod(t, 1_000_000_000)
        return sec.tolist(), nsec.tolist()

    def _publish(self, b: SampleBlock) -> None:
        """Publish a block: the preallocated messages are updated in place, field by field."""
        m, pub, st = self._m_pitch, self._pub_pitch, self._m_pitch.header.stamp
        pos, vel = m.position, m.velocity
        secs, nsecs = self._sec_nsec(b.k)
        for sec, nsec, p, v in zip(secs, nsecs, b.pitch.tolist(), b.pitch_rate.tolist()):
            st.sec, st.nanosec = sec, nsec
            pos[0], vel[0] = p, v
            pub.publish(m)
        m, pub, st = self._m_plunge, self._pub_plunge, self._m_plunge.header.stamp
        pos, vel = m.position, m.velocity
        ma, puba, sta = self._m_accel, self._pub_accel, self._m_accel.header.stamp
        lin = ma.linear_acceleration
        secs, nsecs = self._sec_nsec(b.accel_k)
        for sec, nsec, h, hd, a in zip(secs, nsecs, b.plunge.tolist(), b.plunge_rate.tolist(),
                                       b.accel.tolist()):
            st.sec, st.nanosec = sec, nsec
            pos[0], vel[0] = h, hd
            pub.publish(m)
            sta.sec, sta.nanosec = sec, nsec
            lin.z = a
            puba.publish(ma)
        m, pub = self._m_speed, self._pub_speed
        for k, u in zip(b.airspeed_k.tolist(), b.airspeed.tolist()):
            stamp(m.header.stamp, self._stamps.ns(k))
            m.twist.linear.x = u
            pub.publish(m)
        self.stats.published += len(b) + 2 * b.accel_k.size + b.airspeed_k.size
        if self.clock_enabled and len(b):
            stamp(self._m_clock.clock, self._stamps.ns(int(b.k[-1])))
            self._pub_clock.publish(self._m_clock)

    def close(self) -> None:
        """At the end of the run (stop_after_s; not after a signal): the subscribers confirm
        every sample before the publishers go, so a subscriber that the machine left behind
        (or a stopped one that resumes within ACK_LIMIT_S) still gets the last samples."""
        if not (self.finished.done() and self.finished.result()):
            return
        late = wait_for_acks((self._pub_pitch, self._pub_plunge, self._pub_accel, self._pub_speed))
        if late:
            self.get_logger().warning(f"{', '.join(late)}: not every sample acknowledged by the "
                                      f"subscribers at the end; a slow one may miss the last samples")

    # -- diagnostics --------------------------------------------------------------------
    def _level(self) -> tuple[bytes, str]:
        s = self.stats
        if s.diverged_window:
            return DiagnosticStatus.ERROR, "simulation diverged; restarted from rest"
        if s.dropped_window:
            return DiagnosticStatus.WARN, f"{s.dropped_window} samples dropped (fell behind wall time)"
        if s.lag_s > self._lag_warn_s:
            return DiagnosticStatus.WARN, f"late: a sample published {s.lag_s * 1e3:.0f} ms after its due time"
        if not self._started:
            return DiagnosticStatus.OK, "waiting for subscribers"
        return DiagnosticStatus.OK, "real time"

    def _publish_diagnostics(self, now: float) -> None:
        wall0, cpu0 = self._cpu_mark
        cpu = time.process_time()
        cpu_pct = 100.0 * (cpu - cpu0) / max(now - wall0, 1e-9)
        self._cpu_mark = (now, cpu)
        level, message = self._level()
        s = self.stats
        values = {
            "lag_ms": s.lag_s * 1e3, "lag_max_ms": s.lag_max_s * 1e3,
            "samples_dropped": s.dropped, "samples_dropped_window": s.dropped_window,
            "messages_published": s.published, "sim_time_s": self.sim.time_s,
            "speed_mps": float(self.sim.speeds(np.array([self.sim.k]))[0]),
            "time_factor": self._time_factor, "cpu_percent": cpu_pct,
            "period_ms": self._period * 1e3, "window_s": now - wall0,
        }
        st = DiagnosticStatus(level=level, name=DIAG_NAME, hardware_id=interface.HARDWARE_ID,
                              message=message,
                              values=[KeyValue(key=k, value=repr(float(v)) if isinstance(v, float) else str(v))
                                      for k, v in values.items()])
        msg = DiagnosticArray(status=[st])
        stamp(msg.header.stamp, self._stamps.ns(max(self.sim.k - 1, 0)))
        msg.header.frame_id = interface.FRAME_ID
        self._pub_diag.publish(msg)
        s.new_window()
        self._next_diag = now + self._diag_period


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "simulator", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(SimulatorNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
