"""The one owner of the sensor/estimator interface (aeroelastic_twin/interface.py).

Round trip Estimate -> diagnostic_msgs/DiagnosticArray -> CDR bytes (rosbags, what a bag
holds) -> Estimate, exact to the bit; the conversion is generic over the dataclass fields
(a dataclass with nested, dict, tuple and optional fields goes through it unchanged);
interface.py stays free of ROS; the topic table is the one the other modules use.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from aeroelastic_twin import interface
from aeroelastic_twin.estimation.online import Estimate, EstimatorConfig, OnlineEstimator


def _estimate(**over) -> Estimate:
    base = dict(
        stamp_s=123.456789012, speed_mps=10.5, frequencies_hz=np.array([1.9071234567, 4.2e-3]),
        damping_ratios=np.array([0.0123, float("nan")]), damping_std=np.array([1e-4, float("inf")]),
        flutter_margin=0.1 + 0.2, predicted_flutter_speed_mps=10.8412, predicted_flutter_speed_low_mps=10.66,
        predicted_flutter_speed_high_mps=11.37, model_flutter_speed_mps=10.9, lco_predicted_pitch_amplitude_rad=0.0,
        lco_predicted_plunge_amplitude_m=-0.0, lco_measured_pitch_amplitude_rad=5e-324,
        lco_measured_plunge_amplitude_m=1.7976931348623157e308, lco_onset=True, level="WARN",
        message="flutter margin 0.25 < 0.3, with a comma", events=("speed_change", "nan_samples:encoder/pitch"),
        values={"q_pa": 64.3, "update_ms": 12.0},
        # fields helper C added for the fusion and the bifurcation forecast
        flutter_methods=({"method": "zimmerman-weissenburger", "flutter_speed_mps": 10.84, "used": True,
                          "reason": "narrowest band"},
                         {"method": "damping-extrapolation", "flutter_speed_mps": float("nan"), "used": False,
                          "reason": "fewer than 2 dwells"}),
        highest_stable_speed_mps=10.5, forecast_criticality="supercritical", forecast_confidence=0.8,
        forecast_lco=({"speed_mps": 11.0, "pitch_amplitude_rad": 0.02, "plunge_amplitude_m": 0.003},),
        warnings=("methods disagree by 0.4 m/s",))
    base.update(over)
    names = {f.name for f in dataclasses.fields(Estimate)}
    return Estimate(**{k: v for k, v in base.items() if k in names})


def _same(x, y) -> bool:
    """Equal values of equal types, NaN equal to NaN, recursively."""
    if dataclasses.is_dataclass(x):
        return type(x) is type(y) and all(_same(getattr(x, f.name), getattr(y, f.name))
                                          for f in dataclasses.fields(x))
    if isinstance(x, np.ndarray):
        return isinstance(y, np.ndarray) and x.shape == y.shape and np.array_equal(x, y, equal_nan=True)
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return type(x) is type(y) and len(x) == len(y) and all(map(_same, x, y))
    if isinstance(x, float) and math.isnan(x):
        return isinstance(y, float) and math.isnan(y)
    return type(x) is type(y) and x == y


def _assert_same(a, b) -> None:
    for f in dataclasses.fields(a):
        assert _same(getattr(a, f.name), getattr(b, f.name)), (f.name, getattr(a, f.name), getattr(b, f.name))


def test_estimate_round_trips_through_the_message_exactly():
    e = _estimate()
    msg = interface.estimate_to_message(e)
    assert msg.header.stamp.sec == 123 and msg.header.stamp.nanosec == 456789012
    assert msg.header.frame_id == interface.FRAME_ID
    status = msg.status[0]
    assert status.name == interface.ESTIMATE and status.level == bytes([interface.LEVEL_CODES["WARN"]])
    keys = {kv.key for kv in status.values}
    assert {"flutter_margin", "frequencies_hz[0]", "frequencies_hz[1]", "events[1]", "values.q_pa"} <= keys
    back = interface.estimate_from_message(msg)
    _assert_same(e, back)
    assert back.flutter_margin == 0.1 + 0.2  # repr: the shortest text that reads back the same double


def _nested_estimate() -> Estimate:
    """Every kind of value the Estimate holds, nested as the fusion (estimation.fusion
    FlutterMethodResult.to_dict) and the bifurcation forecast write them."""
    nan, inf = float("nan"), float("inf")
    return _estimate(
        flutter_methods=({"method": "zimmerman-weissenburger", "flutter_speed_mps": 10.84,
                          "flutter_speed_low_mps": None, "flutter_speed_high_mps": 11.2, "used": True,
                          "reason": "narrowest band, \"quoted\", ünïcode", "speeds_mps": [8.0, 9.0, 10.5]},
                         {"method": "damping-extrapolation", "flutter_speed_mps": nan, "used": False,
                          "reason": "", "speeds_mps": [], "extra": {"n": 3, "band": [inf, -inf]}}),
        forecast_lco=({"speed_mps": 11.0, "pitch_amplitude_rad": 0.1 + 0.2, "plunge_amplitude_m": None,
                       "stable": True},
                      {"speed_mps": 11.5, "pitch_amplitude_rad": 5e-324, "plunge_amplitude_m": 0.003,
                       "stable": False}),
        warnings=("methods disagree by 0.4 m/s", ""))


def test_nested_lists_dicts_and_none_round_trip_exactly():
    """The old flat keys turned speeds_mps into NaN and dropped plunge_amplitude_m=None."""
    e = _nested_estimate()
    back = interface.estimate_from_message(interface.estimate_to_message(e))
    _assert_same(e, back)
    assert back.flutter_methods[0]["speeds_mps"] == [8.0, 9.0, 10.5]
    assert "plunge_amplitude_m" in back.forecast_lco[0] and back.forecast_lco[0]["plunge_amplitude_m"] is None
    assert back.forecast_lco[0]["pitch_amplitude_rad"] == 0.1 + 0.2
    assert math.isnan(back.flutter_methods[1]["flutter_speed_mps"])
    # the nested field is one key holding JSON; flat fields keep their flat keys
    fields = interface.estimate_to_fields(e)
    assert "flutter_methods" in fields and not any(k.startswith("flutter_methods[") for k in fields)
    assert fields["values.q_pa"] == "64.3" and fields["frequencies_hz[1]"] == repr(4.2e-3)


def test_estimate_round_trips_through_cdr_bytes_as_a_bag_holds_them():
    from rclpy.serialization import serialize_message

    from aeroelastic_twin.bags.bagio import typestore

    for e in (_estimate(events=(), values={}, message=""), _nested_estimate()):
        raw = serialize_message(interface.estimate_to_message(e))
        decoded = typestore().deserialize_cdr(raw, interface.DIAGNOSTIC_ARRAY)  # rosbags, no rclpy
        _assert_same(e, interface.estimate_from_message(decoded))


@dataclasses.dataclass(frozen=True)
class _Method:
    speed_mps: float
    used: bool
    reason: str


@dataclasses.dataclass(frozen=True)
class _Future:
    """Shapes a later Estimate may take: nested dataclasses, dicts of them, optional fields."""

    stamp_s: float
    level: str
    message: str
    methods: dict[str, _Method]
    fused: _Method | None
    band: tuple[float, float]
    counts: tuple[int, ...]
    lco_list: list[float]
    missing_later: float = 7.5


def test_conversion_is_generic_over_new_fields():
    f = _Future(1.5, "OK", "", {"zw": _Method(10.8, True, "narrowest band"),
                                "damping": _Method(float("nan"), False, "no 2 dwells")},
                None, (10.1, 11.2), (3, 4, 5), [0.01, 0.02])
    fields = interface.estimate_to_fields(f)
    assert fields["methods.zw.reason"] == "narrowest band" and "fused" not in str(list(fields))
    back = interface.estimate_from_fields(fields, _Future)
    assert back.methods["zw"] == f.methods["zw"] and math.isnan(back.methods["damping"].speed_mps)
    assert back.fused is None and back.band == (10.1, 11.2) and back.counts == (3, 4, 5)
    assert back.lco_list == [0.01, 0.02]
    # a message from an older estimator without a field: the default, not an error
    del fields["missing_later"]
    assert interface.estimate_from_fields(fields, _Future).missing_later == 7.5


def test_a_message_without_an_estimate_is_refused_with_its_topic():
    msg = interface.estimate_to_message(_estimate())
    msg.status[0].name = "something else"
    with pytest.raises(ValueError, match="estimator/estimate"):
        interface.estimate_from_message(msg)


def test_estimates_from_the_online_estimator_round_trip():
    """A real estimate of the core estimator (fields as the estimator has them today)."""
    rng = np.random.default_rng(3)
    est = OnlineEstimator(None, EstimatorConfig(min_dwell_s=5.0, window_s=10.0))
    t = np.arange(0, 12.0, 1e-3)
    alpha = 0.01 * np.exp(-0.3 * t) * np.sin(2 * np.pi * 2.0 * t) + 1e-4 * rng.standard_normal(t.size)
    h = 0.002 * np.exp(-0.2 * t) * np.sin(2 * np.pi * 1.2 * t) + 1e-5 * rng.standard_normal(t.size)
    est.add_speed(np.arange(0, 12.0, 0.05), np.full(240, 8.0))
    est.add_pitch(t, alpha)
    est.add_plunge(t, h)
    e = est.update(12.0)
    assert e is not None
    _assert_same(e, interface.estimate_from_message(interface.estimate_to_message(e)))


def test_columns_of_estimates():
    cols = interface.estimate_columns([_estimate(), _estimate(lco_onset=False, level="ERROR")])
    assert cols["lco_onset"].tolist() == [1.0, 0.0]
    assert cols["level_code"].tolist() == [1.0, 2.0]
    assert cols["frequencies_hz[0]"].tolist() == [1.9071234567] * 2


def test_interface_imports_no_ros():
    code = ("import sys, aeroelastic_twin.interface; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'diagnostic_msgs', 'rosbags', "
            "'rerun', 'matplotlib', 'std_msgs')]; print(bad); assert not bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_topic_table_is_the_one_the_modules_use():
    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.estimation import online
    from aeroelastic_twin.session.data import SIGNALS

    assert online.TOPICS == tuple(interface.SENSORS)
    assert {topic for topic, _ in SIGNALS.values()} == set(interface.SENSORS)
    assert {k: bagio.TOPICS[k] for k in interface.SENSOR_TOPICS} == interface.SENSOR_TOPICS
    assert interface.JOINT_NAMES == {"encoder/pitch": "pitch", "plunge": "plunge"}  # docs/interfaces.md


def test_qos_data_becomes_the_rclpy_profiles():
    pytest.importorskip("rclpy")
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from aeroelastic_twin.nodes import ros_common

    for spec, profile, depth in ((interface.DATA_QOS, ros_common.DATA_QOS, 5000),
                                 (interface.DATA_SUB_QOS, ros_common.DATA_SUB_QOS, 10000),
                                 (interface.CONTROL_QOS, ros_common.CONTROL_QOS, 10)):
        assert spec.depth == profile.depth == depth  # docs/interfaces.md, QoS table
        assert profile.reliability == ReliabilityPolicy.RELIABLE
        assert profile.history == HistoryPolicy.KEEP_LAST and profile.durability == DurabilityPolicy.VOLATILE
    best = ros_common.qos_profile(interface.QosSpec(depth=5, reliability=interface.BEST_EFFORT))
    assert best.reliability == ReliabilityPolicy.BEST_EFFORT and best.depth == 5


def test_a_late_estimate_subscription_still_receives_the_first_estimates(ros_domain_id: int) -> None:
    """The estimate topic is transient local (interface.ESTIMATE_QOS): a subscription that
    matches after estimates were published (a recorder whose discovery of the estimator
    finishes late) still receives them, in order, over real DDS. A volatile publisher
    (interface.DATA_QOS) would deliver none of them: that is checked too, so the test can fail."""
    rclpy = pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray

    from aeroelastic_twin.nodes import ros_common

    def received_after_late_join(publisher_qos) -> list[float]:
        pub_node = rclpy.create_node("late_join_pub")
        sub_node = rclpy.create_node("late_join_sub")
        try:
            pub = pub_node.create_publisher(DiagnosticArray, interface.ESTIMATE, publisher_qos)
            for k in range(3):
                pub.publish(interface.estimate_to_message(_estimate(stamp_s=float(k + 1))))
            got: list[float] = []
            sub_node.create_subscription(DiagnosticArray, interface.ESTIMATE,
                                         lambda m: got.append(interface.estimate_from_message(m).stamp_s),
                                         ros_common.subscription_qos(interface.ESTIMATE))
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and len(got) < 3:
                rclpy.spin_once(pub_node, timeout_sec=0.01)
                rclpy.spin_once(sub_node, timeout_sec=0.05)
            if publisher_qos is ros_common.DATA_QOS:  # a volatile writer: give it the same time
                end = time.monotonic() + 2.0
                while time.monotonic() < end:
                    rclpy.spin_once(sub_node, timeout_sec=0.05)
            return got
        finally:
            pub_node.destroy_node()
            sub_node.destroy_node()

    rclpy.init()
    try:
        assert received_after_late_join(ros_common.ESTIMATE_QOS) == [1.0, 2.0, 3.0]
        # A transient-local reader does not match a volatile writer (requested > offered).
        assert received_after_late_join(ros_common.DATA_QOS) == []
    finally:
        rclpy.try_shutdown()
    for name in interface.SENSORS:
        assert interface.subscription_qos(name) == interface.DATA_SUB_QOS
    assert interface.subscription_qos(interface.DIAGNOSTICS) == interface.CONTROL_QOS
