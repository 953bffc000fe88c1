"""A real ``colcon build`` of this package, checked the way ``ros2 run`` uses it.

The repository is copied into a temporary colcon workspace and built with the
colcon that requirements.txt installs next to this interpreter (the default
isolated install layout, as on a ROS 2 machine). The install tree must hold the
ament index marker, the manifest, the config YAMLs and one executable per node
in ``lib/aeroelastic_twin/``; ``source install/setup.bash`` followed by the
ament index lookup that ``ros2 run`` performs must find each executable.
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = "aeroelastic_twin"
NODE_EXECUTABLES = ("simulator", "estimator", "rerun_logger", "recorder", "player", "session")

#: Not copied into the workspace: local environments, build outputs, caches, recordings.
COPY_IGNORE = shutil.ignore_patterns(
    ".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info",
    ".pytest_cache", ".hypothesis", "bags", "twin_session_*", "*.rrd", "*.mcap", "*.db3",
)

#: Run inside the sourced workspace: resolve executables as `ros2 run` does
#: (ros2run.api.get_executable_path: package prefix from the ament index, then
#: lib/<package>/<executable>, which must be an executable file).
LOOKUP_SCRIPT = """
import json, os, sys
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from aeroelastic_twin.resources import config_path
pkg, names, config = sys.argv[1], sys.argv[2].split(","), sys.argv[3]
prefix = get_package_prefix(pkg)
found = {}
for name in names:
    path = os.path.join(prefix, "lib", pkg, name)
    found[name] = path if os.path.isfile(path) and os.access(path, os.X_OK) else None
print(json.dumps({
    "prefix": prefix,
    "share": get_package_share_directory(pkg),
    "executables": found,
    "config": str(config_path(config)),
}))
"""


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False)


def _sourced(command: str) -> list[str]:
    """A bash command line that first sources the workspace's install/setup.bash."""
    return ["bash", "-c", f"source install/setup.bash && {command}"]


@pytest.fixture(scope="module")
def colcon_workspace(repo_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A workspace with this repository built by ``colcon build``; returns its root."""
    colcon = Path(sys.executable).parent / "colcon"
    assert colcon.is_file(), f"colcon not found at {colcon}; install requirements.txt into this environment"
    ws = tmp_path_factory.mktemp("colcon") / "ws"
    shutil.copytree(repo_root, ws / "src" / PACKAGE, ignore=COPY_IGNORE)
    env = dict(os.environ)
    # An outer ROS or colcon environment must not leak into the build.
    for var in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env.pop(var, None)
    result = _run(
        [str(colcon), "build", "--base-paths", "src", "--build-base", "build", "--install-base", "install"],
        cwd=ws, env=env, timeout=300,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return ws


@pytest.mark.slow
def test_install_tree_layout(colcon_workspace: Path, repo_root: Path) -> None:
    prefix = colcon_workspace / "install" / PACKAGE
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    assert (prefix / "share" / PACKAGE / "package.xml").is_file()
    for name in NODE_EXECUTABLES:
        exe = prefix / "lib" / PACKAGE / name
        assert exe.is_file(), f"{exe} missing"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
    source_configs = sorted(p.name for p in (repo_root / "config").glob("*.yaml"))
    installed_configs = sorted(p.name for p in (prefix / "share" / PACKAGE / "config").glob("*.yaml"))
    assert source_configs, "config/ holds no *.yaml to install"
    assert installed_configs == source_configs
    # the Fast DDS participant profile the nodes load (nodes/ros_common.dds_defaults)
    assert (prefix / "share" / PACKAGE / "config" / "fastdds.xml").read_bytes() == \
        (repo_root / "config" / "fastdds.xml").read_bytes()


@pytest.mark.slow
def test_ros2_run_lookup_after_sourcing(colcon_workspace: Path, repo_root: Path, ros_env: dict[str, str]) -> None:
    config = sorted(p.name for p in (repo_root / "config").glob("*.yaml"))[0]
    cmd = shlex.join([sys.executable, "-c", LOOKUP_SCRIPT, PACKAGE, ",".join(NODE_EXECUTABLES), config])
    result = _run(_sourced(cmd), cwd=colcon_workspace, env=ros_env, timeout=60)
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout.strip().splitlines()[-1])
    prefix = colcon_workspace / "install" / PACKAGE
    assert Path(found["prefix"]) == prefix
    for name in NODE_EXECUTABLES:
        assert found["executables"][name] == str(prefix / "lib" / PACKAGE / name)
    # The installed copy of the package finds its configs through the ament index.
    assert Path(found["config"]) == prefix / "share" / PACKAGE / "config" / config


@pytest.mark.slow
def test_node_executables_answer_help(colcon_workspace: Path, ros_env: dict[str, str]) -> None:
    # Every node executable, as `ros2 run` would start it, answers --help.
    for name in NODE_EXECUTABLES:
        result = _run(_sourced(f"install/{PACKAGE}/lib/{PACKAGE}/{name} --help"),
                      cwd=colcon_workspace, env=ros_env, timeout=60)
        assert result.returncode == 0, f"{name} --help failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
        assert result.stdout.strip(), f"{name} --help printed nothing"
