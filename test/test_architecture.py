"""The import rule of docs/architecture.md, held by tests.

Two views of the same rule. In a fresh interpreter, importing every module of a
subpackage must not load a package it may not use (what actually happens at import
time, including what our imports pull in transitively). And every import statement of
every module, also those inside functions (lazy imports), must name only packages and
subpackages its layer may use: that is where "depends downward only" is checked.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = "aeroelastic_twin"
ROOT = Path(__file__).resolve().parent.parent / PACKAGE

CORE = ("physics", "nonlinear", "rig", "estimation", "session", "discrepancy")
EDGES = ("bags", "viz", "nodes", "commands")
#: Top-level helper modules: any layer may import them (cli.py, the entry point, is its own layer).
HELPERS = ("errors", "resources", "progress", "jsonable", "interface")

#: Subpackages (and helpers) each layer may import; each may always import itself.
INTERNAL = {
    "physics": set(),
    "nonlinear": {"physics"},
    "rig": {"physics", "nonlinear"},
    "estimation": {"physics", "nonlinear"},
    "session": {"physics", "nonlinear", "rig", "estimation"},
    "discrepancy": {"physics", "nonlinear", "rig", "estimation", "session"},
    "bags": set(CORE),
    "viz": set(CORE) | {"bags"},
    "nodes": set(CORE) | {"bags", "viz", "cli"},
    "commands": set(CORE) | {"bags", "viz", "cli"},
    "cli": {"commands"},
    # helpers are the bottom: no subpackage, except that the interface builds the
    # estimator's Estimate dataclass from a message (a lazy import, inside a function)
    "errors": set(), "resources": set(), "progress": set(), "jsonable": set(),
    "interface": {"estimation"},
}

SCIENTIFIC = {"numpy", "scipy", "yaml"}
#: Third-party packages each layer may import (anywhere in a module, lazily or not).
THIRD_PARTY = {
    **{name: SCIENTIFIC for name in CORE},
    # numba compiles the generated integration kernel, lazily and only if installed
    "nonlinear": SCIENTIFIC | {"numba"},
    "bags": SCIENTIFIC | {"rosbags", "mcap"},
    # rerun_cli: rerun-sdk's viewer binary; pyarrow: the column data of rerun's chunk reader
    "viz": SCIENTIFIC | {"matplotlib", "rerun", "rerun_cli", "pyarrow"},
    "nodes": SCIENTIFIC | {"rclpy", "builtin_interfaces", "rcl_interfaces", "diagnostic_msgs",
                           "geometry_msgs", "sensor_msgs", "std_msgs", "rosgraph_msgs"},
    "commands": SCIENTIFIC,
    "cli": {"numpy"},
    "errors": set(),
    "resources": {"ament_index_python"},  # optional, lazy: finds a colcon install
    "progress": {"tqdm"},  # pure Python, loaded when a bar is drawn
    "jsonable": {"numpy"},
    "interface": {"numpy", "diagnostic_msgs"},  # the message class only in to/from_message
}

ROS = {"rclpy", "rcl_interfaces", "builtin_interfaces", "ament_index_python", "rosidl_parser",
       "std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs", "rosgraph_msgs"}
#: Packages that importing an edge subpackage must not load (its own edge libraries may load).
FORBIDDEN_AT_IMPORT = {
    "bags": ROS | {"rerun", "matplotlib"},
    "viz": ROS | {"rosbags", "mcap"},
    "nodes": {"matplotlib", "tqdm"},
    # the CLI's edge libraries load only when a command needs them (fast --help)
    "commands": ROS | {"rosbags", "mcap", "rerun", "matplotlib", "numba", "tqdm"},
}

#: Runs in a fresh interpreter: import every module of a package, print what got loaded.
PROBE = """
import importlib, json, pkgutil, sys
before = set(sys.modules)
name = sys.argv[1]
mod = importlib.import_module(name)
for info in pkgutil.iter_modules(getattr(mod, '__path__', []), name + '.'):
    importlib.import_module(info.name)
loaded = {m.split('.')[0] for m in set(sys.modules) - before}
print(json.dumps(sorted(loaded)))
"""


def loaded_packages(module: str) -> set[str]:
    """Top-level names of the packages that importing ``module`` (and its modules) loads."""
    proc = subprocess.run([sys.executable, "-c", PROBE, module], capture_output=True, text=True,
                          timeout=120, cwd=ROOT.parent)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout.splitlines()[-1]))


def third_party(names: set[str]) -> set[str]:
    """The third-party packages among top-level module names (no stdlib, no private
    extension modules such as scipy's ``_cython_*``, not this package)."""
    return {n for n in names if n not in sys.stdlib_module_names and not n.startswith("_")
            and n not in (PACKAGE, "cython_runtime")}


@pytest.mark.parametrize("subpackage", CORE)
def test_core_import_loads_only_numpy_scipy_yaml(subpackage):
    extra = third_party(loaded_packages(f"{PACKAGE}.{subpackage}")) - SCIENTIFIC
    assert not extra, f"importing {subpackage} loads {sorted(extra)}"


@pytest.mark.parametrize("subpackage", sorted(FORBIDDEN_AT_IMPORT))
def test_edge_import_loads_no_foreign_edge(subpackage):
    module = f"{PACKAGE}.cli" if subpackage == "commands" else f"{PACKAGE}.{subpackage}"
    loaded = loaded_packages(module)
    if subpackage == "commands":
        loaded |= loaded_packages(f"{PACKAGE}.commands")
    bad = loaded & FORBIDDEN_AT_IMPORT[subpackage]
    assert not bad, f"importing {subpackage} loads {sorted(bad)}"


@pytest.mark.parametrize("helper", HELPERS)
def test_helpers_import_no_third_party_package(helper):
    extra = third_party(loaded_packages(f"{PACKAGE}.{helper}"))
    assert not extra, f"importing {helper} loads {sorted(extra)}"


def test_the_probe_sees_what_an_import_loads():
    # the same probe on a module that does load an edge library, and on one that does not
    assert "rerun" in third_party(loaded_packages(f"{PACKAGE}.viz.rerun_io"))
    assert not third_party(loaded_packages(f"{PACKAGE}.errors"))


def layer_of(path: Path) -> str:
    """'physics', ..., or the helper's name for a top-level module."""
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imported_names(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in the file, lazy ones included; relative
    imports resolved, and ``from aeroelastic_twin import x`` read as ``aeroelastic_twin.x``."""
    package = ".".join((PACKAGE,) + path.relative_to(ROOT).parent.parts)
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0]
                base = f"{parent}.{base}" if base else parent
            if base == PACKAGE:
                out += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
            else:
                out.append((node.lineno, base))
    return out


def violations(path: Path) -> list[str]:
    layer = layer_of(path)
    allowed_internal = INTERNAL[layer] | {layer} | set(HELPERS)
    found = []
    for line, name in imported_names(path):
        parts = name.split(".")
        if parts[0] == PACKAGE:
            # the package itself (e.g. its __version__) is not a layer
            if len(parts) > 1 and not parts[1].startswith("__") and parts[1] not in allowed_internal:
                found.append(f"{path.relative_to(ROOT.parent)}:{line} imports {name} (layer {layer})")
        elif parts[0] not in sys.stdlib_module_names and parts[0] not in THIRD_PARTY[layer]:
            found.append(f"{path.relative_to(ROOT.parent)}:{line} imports {name} (layer {layer})")
    return found


def modules_of(layer: str) -> list[Path]:
    folder = ROOT / layer
    return sorted(folder.rglob("*.py")) if folder.is_dir() else [ROOT / f"{layer}.py"]


@pytest.mark.parametrize("layer", CORE + EDGES + HELPERS + ("cli",))
def test_imports_depend_downward_only(layer):
    found = [v for path in modules_of(layer) for v in violations(path)]
    assert not found, "\n".join(found)


def test_every_module_belongs_to_a_layer():
    layers = set(CORE + EDGES + HELPERS + ("cli",))
    strays = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*.py")
              if "__pycache__" not in p.parts and p.name != "__init__.py" and layer_of(p) not in layers]
    assert not strays, f"modules outside the layers of docs/architecture.md: {strays}"


@pytest.mark.parametrize("subpackage", CORE + EDGES)
def test_subpackage_says_what_it_owns_and_may_import(subpackage):
    doc = ast.get_docstring(ast.parse((ROOT / subpackage / "__init__.py").read_text()))
    assert doc and "import" in doc.lower(), f"{subpackage}/__init__.py needs a docstring with its import rule"


def test_the_checker_catches_an_upward_import(tmp_path, monkeypatch):
    # a physics module importing the discrepancy workflow, lazily inside a function
    fake_root = tmp_path / PACKAGE
    (fake_root / "physics").mkdir(parents=True)
    bad = fake_root / "physics" / "bad.py"
    bad.write_text("def f():\n    from aeroelastic_twin.discrepancy import workflow\n    import rclpy\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", fake_root)
    found = violations(bad)
    assert len(found) == 2 and "discrepancy" in found[0] and "rclpy" in found[1]


def test_ruff_finds_nothing():
    # pyproject.toml [tool.ruff]: pyflakes, pycodestyle, isort over the whole tree
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."],
                          capture_output=True, text=True, timeout=300, cwd=ROOT.parent)
    assert proc.returncode == 0, proc.stdout + proc.stderr
