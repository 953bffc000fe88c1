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


def test_session_params_file_names_declared_parameters(repo_root):
    doc = yaml.safe_load((repo_root / "config" / "session.yaml").read_text())
    for section, body in doc.items():
        values = body["ros__parameters"]
        targets = NODES.values() if section == "/**" else [NODES[section]]
        for key, value in values.items():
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
