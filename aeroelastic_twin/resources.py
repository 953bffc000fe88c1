"""Locate files shipped with the package: the YAML configs in ``config/`` and the
measured data in ``data/`` (e.g. ``data/bristol-flutter-rig``).

The top-level ``config/`` folder of the source tree is the single source of the
default configurations. It is reachable in three layouts:

- a source checkout or an editable (``pip install -e .``) install: ``<tree>/config/``;
- a ``colcon build`` install: ``<prefix>/share/aeroelastic_twin/config/``, found
  through the ament index the way ``ros2 run`` finds executables;
- a plain ``pip install .``: ``<sys.prefix>/share/aeroelastic_twin/config/``.

Pure standard library: ``ament_index_python`` is imported only when needed and
only if it is there, so the core keeps working without ROS.
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE_NAME = "aeroelastic_twin"

#: The source tree (or editable checkout) this module was loaded from.
SOURCE_ROOT = Path(__file__).resolve().parent.parent


def _ament_share_dir() -> Path | None:
    """Return the package's ament share directory, or None if it is not indexed."""
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE_NAME, print_warning=False))
    except (LookupError, OSError):
        # PackageNotFoundError is a KeyError; an unset AMENT_PREFIX_PATH is an OSError.
        return None


def config_dirs() -> list[Path]:
    """Folders searched for configuration files, in the order they are tried.

    Returns
    -------
    list of Path
        ``<source tree>/config``, then ``<ament share>/config`` when the package
        is in the ament index, then ``<sys.prefix>/share/aeroelastic_twin/config``.
        The folders need not exist.
    """
    return _shipped_dirs("config")


def _shipped_dirs(kind: str) -> list[Path]:
    """<source tree>/kind, <ament share>/kind (when indexed), <sys.prefix>/share/<pkg>/kind."""
    dirs = [SOURCE_ROOT / kind]
    share = _ament_share_dir()
    if share is not None:
        dirs.append(share / kind)
    dirs.append(Path(sys.prefix) / "share" / PACKAGE_NAME / kind)
    return dirs


def config_path(name: str | Path) -> Path:
    """Resolve a configuration file name to an existing path.

    Parameters
    ----------
    name : str or Path
        A path to an existing file (returned as given), or a name relative to a
        config folder, e.g. ``"abdelkefi2013.yaml"``.

    Returns
    -------
    Path
        The first existing file among: ``name`` itself, then ``name`` inside each
        folder of :func:`config_dirs`, in that order.

    Raises
    ------
    FileNotFoundError
        If no candidate exists; the message lists every place looked.
    """
    if str(name) == "":
        raise FileNotFoundError("config name must not be empty")
    given = Path(name).expanduser()
    if given.is_file():
        return given
    looked = [given.absolute()]
    if not given.is_absolute():
        for folder in config_dirs():
            candidate = folder / given
            if candidate.is_file():
                return candidate
            looked.append(candidate)
    places = ", ".join(str(p) for p in looked)
    raise FileNotFoundError(f"config file {str(name)!r} not found; looked at: {places}")


def data_dirs() -> list[Path]:
    """Folders searched for shipped data sets, in the order they are tried (as :func:`config_dirs`)."""
    return _shipped_dirs("data")


def data_path(name: str | Path) -> Path:
    """Resolve a shipped data file or folder, e.g. ``"bristol-flutter-rig/model1"``.

    Raises
    ------
    FileNotFoundError
        If no data folder holds ``name``; the message lists every place looked.
    """
    if str(name) == "":
        raise FileNotFoundError("data name must not be empty")
    looked = []
    for folder in data_dirs():
        candidate = folder / name
        if candidate.exists():
            return candidate
        looked.append(candidate)
    raise FileNotFoundError(f"data {str(name)!r} not found; looked at: {', '.join(map(str, looked))}")
