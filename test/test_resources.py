"""config_path(): where the package finds its YAML configs, in which order."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from aeroelastic_twin import resources
from aeroelastic_twin.resources import config_path


def _write(path: Path, text: str = "name: test\n") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _fake_ament_prefix(prefix: Path, config_name: str) -> Path:
    """A minimal install prefix that the ament index lists aeroelastic_twin in."""
    _write(prefix / "share" / "ament_index" / "resource_index" / "packages" / "aeroelastic_twin", "")
    return _write(prefix / "share" / "aeroelastic_twin" / "config" / config_name)


@pytest.fixture
def isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No source tree config, no ament index, an empty sys.prefix: nothing found."""
    monkeypatch.setattr(resources, "SOURCE_ROOT", tmp_path / "src")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_repository_configs_resolve_to_the_source_tree(repo_root: Path) -> None:
    names = sorted(p.name for p in (repo_root / "config").glob("*.yaml"))
    assert {"abdelkefi2013.yaml", "bristol_model1.yaml", "session.yaml"} <= set(names)
    for name in names:
        assert config_path(name) == repo_root / "config" / name


def test_existing_path_is_returned_as_given(isolated: Path) -> None:
    f = _write(isolated / "elsewhere" / "mine.yaml")
    assert config_path(f) == f
    assert config_path(str(f)) == f
    assert config_path("elsewhere/mine.yaml") == Path("elsewhere/mine.yaml")


def test_source_tree_config(isolated: Path) -> None:
    f = _write(isolated / "src" / "config" / "a.yaml")
    assert config_path("a.yaml") == f


def test_ament_share_config(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = _fake_ament_prefix(isolated / "ws" / "install" / "aeroelastic_twin", "a.yaml")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(isolated / "ws" / "install" / "aeroelastic_twin"))
    assert config_path("a.yaml") == f


def test_sys_prefix_config(isolated: Path) -> None:
    f = _write(isolated / "prefix" / "share" / "aeroelastic_twin" / "config" / "a.yaml")
    assert config_path("a.yaml") == f


def test_order_source_tree_then_ament_then_sys_prefix(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    in_prefix = _write(isolated / "prefix" / "share" / "aeroelastic_twin" / "config" / "a.yaml")
    in_ament = _fake_ament_prefix(isolated / "ament", "a.yaml")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(isolated / "ament"))
    assert config_path("a.yaml") == in_ament
    in_tree = _write(isolated / "src" / "config" / "a.yaml")
    assert config_path("a.yaml") == in_tree
    in_tree.unlink()
    in_ament.unlink()
    assert config_path("a.yaml") == in_prefix


def test_not_found_names_every_place_looked(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _fake_ament_prefix(isolated / "ament", "other.yaml")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(isolated / "ament"))
    with pytest.raises(FileNotFoundError) as info:
        config_path("missing.yaml")
    message = str(info.value)
    for place in (
        isolated / "missing.yaml",
        isolated / "src" / "config" / "missing.yaml",
        isolated / "ament" / "share" / "aeroelastic_twin" / "config" / "missing.yaml",
        isolated / "prefix" / "share" / "aeroelastic_twin" / "config" / "missing.yaml",
    ):
        assert str(place) in message


def test_missing_absolute_path_is_not_searched_for(isolated: Path) -> None:
    _write(isolated / "src" / "config" / "a.yaml")
    with pytest.raises(FileNotFoundError, match="looked at: [^,]*a.yaml'?$"):
        config_path(isolated / "nowhere" / "a.yaml")


def test_empty_name_is_refused(isolated: Path) -> None:
    with pytest.raises(FileNotFoundError, match="must not be empty"):
        config_path("")


def test_works_without_ament_index_python(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ament_index_python.packages", None)  # import now fails
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(isolated / "ament"))
    f = _write(isolated / "prefix" / "share" / "aeroelastic_twin" / "config" / "a.yaml")
    assert config_path("a.yaml") == f


def test_importing_resources_loads_no_ros_module() -> None:
    code = (
        "import sys, aeroelastic_twin.resources\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "{'rclpy', 'ament_index_python', 'rosbags', 'rerun'})\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_vendored_bristol_data_resolves_to_the_source_tree(repo_root: Path) -> None:
    # data/bristol-flutter-rig ships its licence and README beside the recordings
    root = resources.data_path("bristol-flutter-rig")
    assert root == repo_root / "data" / "bristol-flutter-rig"
    assert (root / "LICENSE").is_file() and (root / "README.md").is_file()
    assert resources.data_path("bristol-flutter-rig/model1").is_dir()


def test_data_not_found_names_every_place_looked(isolated: Path) -> None:
    with pytest.raises(FileNotFoundError) as info:
        resources.data_path("nowhere/x.mat")
    for place in (isolated / "src" / "data" / "nowhere" / "x.mat",
                  isolated / "prefix" / "share" / "aeroelastic_twin" / "data" / "nowhere" / "x.mat"):
        assert str(place) in str(info.value)
    with pytest.raises(FileNotFoundError, match="must not be empty"):
        resources.data_path("")


def test_data_in_sys_prefix_share(isolated: Path) -> None:
    f = _write(isolated / "prefix" / "share" / "aeroelastic_twin" / "data" / "set" / "a.csv", "t,x\n")
    assert resources.data_path("set/a.csv") == f
