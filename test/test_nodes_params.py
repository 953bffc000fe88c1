"""Node parameter tables: the shipped params file names only declared parameters, and the
schedule / pluck / sensor parameters convert to the core's settings (no DDS needed)."""
from __future__ import annotations

import pytest
import yaml

pytest.importorskip("rclpy")

from aeroelastic_twin.errors import ParameterError  # noqa: E402
from aeroelastic_twin.nodes import estimator, player, recorder, rerun_logger, simulator  # noqa: E402

NODES = {"simulator": simulator, "estimator": estimator, "rerun_logger": rerun_logger,
         "recorder": recorder, "player": player}


def _defaults(module) -> dict:
    return {s.name: s.default for s in module.SPECS}


#: Parameters rclpy declares on every node itself.
RCLPY_PARAMETERS = {"use_sim_time": False}


def test_session_params_file_names_declared_parameters(repo_root):
    doc = yaml.safe_load((repo_root / "config" / "session.yaml").read_text())
    for section, body in doc.items():
        values = body["ros__parameters"]
        # '/**' is every node; node sections are '/**/<node>' so that any namespace matches
        assert section == "/**" or section.startswith("/**/"), section
        targets = NODES.values() if section == "/**" else [NODES[section.removeprefix("/**/")]]
        for key, value in values.items():
            if key in RCLPY_PARAMETERS:
                assert isinstance(value, type(RCLPY_PARAMETERS[key])), (section, key)
                continue
            declared = [m for m in targets if key in _defaults(m)]
            assert declared, f"{section}: {key} is declared by no node"
            for m in declared:  # same type as the declared default (rclpy refuses others)
                d = _defaults(m)[key]
                assert isinstance(value, type(d)) or (isinstance(d, float) and isinstance(value, float)), (section, key)


def test_schedule_and_plucks_from_parameters():
    v = _defaults(simulator) | {"schedule.speeds_mps": [8.0, 9.0], "schedule.dwell_s": 10.0,
                                "schedule.ramp_s": 2.0, "plucks.each_dwell_m": 0.004,
                                "plucks.times_s": [3.0], "plucks.h0_m": [0.001]}
    s = simulator.schedule_from_values(v)
    assert s.times == (0.0, 10.0, 12.0, 22.0) and s.speeds == (8.0, 8.0, 9.0, 9.0)
    assert simulator.plucks_from_values(v, s) == [(0.0, 0.004), (3.0, 0.001), (12.0, 0.004)]
    v2 = v | {"schedule.times_s": [0.0, 5.0, 5.0], "schedule.speeds_mps": [8.0, 8.0, 10.0]}
    assert simulator.schedule_from_values(v2)(5.0) == 10.0
    with pytest.raises(ParameterError, match="times_s"):
        simulator.schedule_from_values(v | {"schedule.times_s": [0.0]})
    with pytest.raises(ParameterError, match="h0_m"):
        simulator.plucks_from_values(v | {"plucks.h0_m": []}, s)
    cfg = simulator.sensors_from_values(_defaults(simulator) | {"sensors.encoder_counts_per_rev": 4096})
    assert cfg.encoder_counts_per_rev == 4096 and cfg.accel_decimation == 2


def test_estimator_parameters_mirror_the_core_config():
    import dataclasses

    from aeroelastic_twin.estimation.online import EstimatorConfig

    names = set(_defaults(estimator))
    assert {f.name for f in dataclasses.fields(EstimatorConfig)} <= names
    assert {"warn_margin", "error_margin"} <= names


def test_sample_clock_is_exact():
    from aeroelastic_twin.nodes.ros_common import SampleClock

    assert [SampleClock(1000.0).ns(k) for k in (0, 1, 123456789)] == [0, 10**6, 123456789 * 10**6]
    assert SampleClock(300.0).ns(1) == 3333333 and SampleClock(300.0).ns(3) == 10**7


def test_every_parameter_has_a_description_a_unit_and_a_range():
    """Issue 17: every declared parameter says what it is, in which unit and which range;
    numbers carry a unit (or '1' for dimensionless) and limits, strings choices or free text."""
    for name in ("simulator", "recorder", "player", "estimator", "rerun_logger"):
        module = NODES[name]
        for spec in module.SPECS:
            where = f"{name}.{spec.name}"
            assert len(spec.description) >= 15 and "see " not in spec.description, where
            numeric = isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool)
            numeric = numeric or (isinstance(spec.default, list) and not any(isinstance(x, str) for x in spec.default))
            if numeric:
                assert spec.unit, f"{where}: a number needs a unit ('1' if dimensionless)"
                assert spec.limits is not None, f"{where}: a number needs a range"
            d = spec.descriptor()
            assert spec.unit in d.description and d.additional_constraints, where


def test_out_of_range_and_mistyped_parameters_give_one_line(ros_env):
    """A bad ROS parameter stops the node with one line naming the parameter, the value,
    the allowed range and the unit: no rclpy traceback (issue 15)."""
    import subprocess
    import sys

    cases = [  # (node, parameter, expected pieces of the line)
        ("simulator", "time_factor:=-1.0", ["time_factor", "-1.0", "[0.05, 20]"]),
        ("simulator", "sensors.encoder_rate_hz:=0.0", ["sensors.encoder_rate_hz", "0.0", "[20, 20000]", "Hz"]),
        ("simulator", "time_factor:=1", ["time_factor", "floating-point", "[0.05, 20]"]),
        ("simulator", "schedule.speeds_mps:=[8.0,1000000.0]", ["schedule.speeds_mps", "1000000.0", "m/s"]),
        ("recorder", "storage:=tape", ["storage", "'tape'", "'mcap'", "'sqlite3'"]),
        ("recorder", "flush_period_s:=0.0", ["flush_period_s", "0.0", "[0.05, 60]", "s"]),
        ("player", "rate:=1000.0", ["rate", "1000.0", "[0.01, 100]"]),
        ("estimator", "stale_min_s:=-1.0", ["stale_min_s", "-1.0", "[0, 10]", "s"]),
        ("estimator", "flutter_predictor:=magic", ["flutter_predictor", "'magic'", "'auto'"]),
        ("rerun_logger", "serve_port:=0", ["serve_port", "0", "[1, 65535]"]),
    ]
    for node, param, pieces in cases:
        r = subprocess.run([sys.executable, "-m", f"aeroelastic_twin.nodes.{node}", "--ros-args", "-p", param],
                           capture_output=True, text=True, env=ros_env, timeout=60)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 1, (node, param, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout, (node, param, r.stderr)
        assert len(err) == 1 and err[0].startswith("error: parameter "), (node, param, r.stderr)
        for piece in pieces:
            assert piece in err[0], (node, param, piece, err[0])


def test_bad_files_given_to_nodes_give_one_line(ros_env, tmp_path):
    """A rig config that is not YAML (yaml's message spans 6 lines) and a file that is not a
    bag (the reader's BagWarning came with its file:line and source line): one ``warning:``
    line at most and one ``error:`` line naming the file, exit code 1."""
    import subprocess
    import sys

    (tmp_path / "bad.yaml").write_text("rig: [1,2\n")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file\n" * 10)
    cases = [("simulator", f"rig_config:={tmp_path / 'bad.yaml'}", "not valid YAML"),
             ("estimator", f"rig_config:={tmp_path / 'bad.yaml'}", "not valid YAML"),
             ("player", f"bag:={tmp_path / 'junk.mcap'}", "cannot be read")]
    for node, param, text in cases:
        r = subprocess.run([sys.executable, "-m", f"aeroelastic_twin.nodes.{node}", "--ros-args", "-p", param],
                           capture_output=True, text=True, env=ros_env, timeout=60)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and "Traceback" not in r.stderr, (node, r.stderr)
        assert [ln for ln in lines if not ln.startswith("warning: ")] == [lines[-1]], (node, r.stderr)
        assert lines[-1].startswith("error: ") and text in lines[-1] and str(tmp_path) in lines[-1], lines


def test_nodes_load_the_shipped_fast_dds_profile_unless_the_user_chose_one(tmp_path):
    """nodes/ros_common.dds_defaults: the shipped participant profile (config/fastdds.xml,
    a 3 s lease: test_nodes_session's killed Rerun logger) is set before rclpy.init, but
    a profile the user set, or another RMW, is left alone."""
    import xml.etree.ElementTree as ET

    from aeroelastic_twin.nodes.ros_common import FASTDDS_PROFILE_VARS, dds_defaults

    env: dict[str, str] = {}
    path = dds_defaults(env)
    assert path is not None and all(env[v] == path for v in FASTDDS_PROFILE_VARS)
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    lease = ET.parse(path).getroot().find(".//f:leaseDuration/f:sec", ns)
    assert lease is not None and lease.text == "3"
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(tmp_path / "mine.xml")}
    assert dds_defaults(mine) is None and mine == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(tmp_path / "mine.xml")}
    other = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert dds_defaults(other) is None and "FASTDDS_DEFAULT_PROFILES_FILE" not in other
