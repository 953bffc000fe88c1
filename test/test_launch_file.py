"""launch/twin.launch.py starts the node set of `aeroelastic-twin session` with the same
parameters (issue 17). `launch` is not installable here, so the file is parsed with ast and
its plain-Python part (node_parameters) is run; the session's parameters come from
commands/session.py itself (its ast for the names, its own functions and argument defaults
for the values)."""
from __future__ import annotations

import argparse
import ast

import pytest

from aeroelastic_twin.commands import session as session_cmd


def _launch_module(repo_root):
    """The launch file's module namespace without generate_launch_description (no launch)."""
    tree = ast.parse((repo_root / "launch" / "twin.launch.py").read_text())
    body = [n for n in tree.body if not (isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description")]
    ns: dict = {}
    exec(compile(ast.Module(body=body, type_ignores=[]), "twin.launch.py", "exec"), ns)  # noqa: S102
    return tree, ns


def _session_parameter_names() -> dict[str, set[str]]:
    """Node -> parameter names the session writes (the dict that _write_node_params returns)."""
    tree = ast.parse(open(session_cmd.__file__).read())
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef) and fn.name == "_write_node_params":
            ret = next(n for n in ast.walk(fn) if isinstance(n, ast.Return) and isinstance(n.value, ast.Dict))
            return {k.value: {key.value for key in v.args[2].keys}
                    for k, v in zip(ret.value.keys, ret.value.values)}
    raise AssertionError("commands/session.py: no _write_node_params returning the parameter files")


def _session_defaults() -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    session_cmd.register(parser.add_subparsers())
    return parser.parse_args(["session"])


def test_launch_file_starts_the_session_nodes_with_its_parameters(repo_root):
    tree, ns = _launch_module(repo_root)
    params = ns["node_parameters"]("20260101_000000")
    # the node set: the session's listeners, then the simulator
    assert tuple(ns["LISTENERS"]) == session_cmd.NODES
    assert set(params) == {*session_cmd.NODES, "simulator"}
    gen = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description")
    calls = [c for c in ast.walk(gen) if isinstance(c, ast.Call) and getattr(c.func, "id", "") == "Node"]
    assert len(calls) == 1 and {k.arg for k in calls[0].keywords} >= {"package", "executable", "name", "parameters"}
    assert any(isinstance(c, ast.Constant) and c.value == "aeroelastic_twin" for c in ast.walk(calls[0]))
    # the parameter names: every one the session sets, each declared by its node
    names = _session_parameter_names()
    from aeroelastic_twin.nodes import estimator, recorder, rerun_logger, simulator
    specs = {"simulator": simulator, "estimator": estimator, "rerun_logger": rerun_logger, "recorder": recorder}
    for node, keys in names.items():
        assert keys <= set(params[node]), (node, keys - set(params[node]))
        declared = {s.name for s in specs[node].SPECS}
        assert set(params[node]) <= declared, (node, set(params[node]) - declared)
    # the values: the session's defaults
    args = _session_defaults()
    speeds, dwells = session_cmd._schedule(args)
    times = session_cmd._times(speeds, dwells, args.ramp)
    sim = params["simulator"]
    assert sim["schedule.times_s"] == times
    assert sim["schedule.speeds_mps"] == [u for u in speeds for _ in (0, 1)]
    assert sim["stop_after_s"] == times[-1] == pytest.approx(224.0)
    assert sim["wait_for_subscribers"] == len(session_cmd.NODES)
    assert sim["time_factor"] == args.time_factor and sim["plucks.each_dwell_m"] == args.pluck
    assert sim["turbulence.intensity_mps"] == args.turbulence and sim["seed"] == args.seed
    assert params["estimator"]["min_dwell_s"] == args.min_dwell
    assert params["estimator"].get("time_factor", args.time_factor) == args.time_factor
    assert {p["rig_config"] for p in params.values() if "rig_config" in p} == {args.config}
    # types as declared (rclpy refuses an int for a double parameter)
    for node, values in params.items():
        defaults = {s.name: s.default for s in specs[node].SPECS}
        for key, value in values.items():
            d = defaults[key]
            ok = isinstance(value, type(d)) or (isinstance(d, list) and isinstance(value, list))
            assert ok and not (isinstance(d, float) and isinstance(value, int)), (node, key, value)


def test_setup_installs_the_launch_file(repo_root):
    text = (repo_root / "setup.py").read_text()
    assert "'/launch'" in text and "launch/*.launch.py" in text
