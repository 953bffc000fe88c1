"""package.xml declares every runtime import of the package (issue 17): each third-party
module imported anywhere in aeroelastic_twin/ or launch/ maps to an exec_depend rosdep key
or to a pip-only distribution named in the manifest's note; every exec_depend is imported
somewhere; the test tools imported by test/ are test_depends. Imports are found with ast
(also those inside functions), the standard library by sys.stdlib_module_names."""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET

#: Import name -> rosdep key (ROS packages are their own keys).
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "numba": "python3-numba",
    "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
}
ROS_PACKAGES = {"rclpy", "ament_index_python", "builtin_interfaces", "rcl_interfaces", "std_msgs",
                "sensor_msgs", "geometry_msgs", "rosgraph_msgs", "diagnostic_msgs", "launch", "launch_ros"}
#: Import name -> pip distribution, for modules without a rosdep key.
PIP_ONLY = {"rosbags": "rosbags", "mcap": "mcap", "rerun": "rerun-sdk", "rerun_cli": "rerun-sdk",
            "pyarrow": "pyarrow"}


def _imports(paths) -> dict[str, set[str]]:
    """Top-level module name -> files importing it (absolute imports only)."""
    out: dict[str, set[str]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                out.setdefault(name.split(".")[0], set()).add(path.name)
    return out


def _generated_imports(paths) -> dict[str, set[str]]:
    """Imports in code the package generates at run time (source text in strings, e.g. the
    integrator's numba kernel): lines 'from X import' / 'import X' inside any file."""
    out: dict[str, set[str]] = {}
    for path in paths:
        for m in re.finditer(r"^\s*(?:from|import) ([A-Za-z_][A-Za-z0-9_]*)[ .]", path.read_text(), re.M):
            out.setdefault(m.group(1), set()).add(path.name)
    return out


def _third_party(imports: dict[str, set[str]]) -> dict[str, set[str]]:
    return {m: f for m, f in imports.items()
            if m not in sys.stdlib_module_names and m not in ("aeroelastic_twin", "__future__")}


def _manifest(repo_root):
    text = (repo_root / "package.xml").read_text()
    root = ET.fromstring(text)
    deps = {tag: {e.text.strip() for e in root.findall(tag)} for tag in ("exec_depend", "test_depend")}
    note = re.search(r"pip-only:([^\n]*)", text)
    pip_only = set(note.group(1).split()) if note else set()
    return deps, pip_only


def _key(module: str) -> str | None:
    return module if module in ROS_PACKAGES else ROSDEP_KEYS.get(module)


def test_every_runtime_import_is_declared(repo_root):
    deps, pip_only = _manifest(repo_root)
    files = sorted((repo_root / "aeroelastic_twin").rglob("*.py")) + sorted((repo_root / "launch").glob("*.py"))
    used = _third_party(_imports(files))
    generated = _third_party(_generated_imports(files))
    used |= {m: f for m, f in generated.items() if m in ROSDEP_KEYS or m in PIP_ONLY or m in ROS_PACKAGES}
    missing = {}
    for module, where in used.items():
        key = _key(module)
        if key is not None and key in deps["exec_depend"]:
            continue
        if module in PIP_ONLY and PIP_ONLY[module] in pip_only:
            continue
        missing[module] = sorted(where)
    assert not missing, f"imports without an exec_depend or a pip-only note: {missing}"
    # and nothing declared that no code imports (ament_python is the build tool)
    used_keys = {_key(m) for m in used}
    assert deps["exec_depend"] <= used_keys, deps["exec_depend"] - used_keys
    assert pip_only <= set(PIP_ONLY.values())


def test_test_tools_are_test_depends(repo_root):
    deps, _ = _manifest(repo_root)
    used = _third_party(_imports(sorted((repo_root / "test").glob("*.py"))))
    for tool in ("pytest", "hypothesis"):
        assert tool in used and ROSDEP_KEYS[tool] in deps["test_depend"], tool
    assert "python3-pytest-timeout" in deps["test_depend"]  # a plugin: used via pytest.ini/pyproject


def test_pip_only_packages_are_pinned_for_pip(repo_root):
    """The note sends users to requirements.txt: every pip-only distribution is pinned there
    (pyarrow comes with rerun-sdk)."""
    _, pip_only = _manifest(repo_root)
    pins = {line.split("==")[0].strip().lower() for line in (repo_root / "requirements.txt").read_text().splitlines()
            if "==" in line and not line.lstrip().startswith("#")}
    assert pip_only - {"pyarrow"} <= pins, pip_only - pins
