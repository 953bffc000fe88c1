"""A measurement campaign: many bags, folders of bags and summaries read as one experiment.

A campaign is what a lab records over days: one CBC file per speed and branch, sweeps,
free decays, and summary tables. :func:`load_campaign` takes any mix of

- a rosbag2 folder (a folder holding ``metadata.yaml``) or a single ``.mcap``/``.db3`` file;
- a folder of those (every bag in it, and every summary file in it, in name order);
- a summary file (``.yaml``/``.yml``/``.csv``, discrepancy.features.load_summary);

and merges them into one :class:`MeasuredExperiment`. Each segment keeps its source (the
bag's name in ``label``), its branch and direction and whether it was held by control
(``controlled``: 'auto' guesses from the bag name, 'cbc' in it, as
``experiment_from_session`` does).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from aeroelastic_twin.discrepancy.features import (
    MeasuredExperiment,
    experiment_from_session,
    load_summary,
    merge_experiments,
)
from aeroelastic_twin.errors import DataError

SUMMARY_SUFFIXES = (".yaml", ".yml", ".csv")
BAG_FILE_SUFFIXES = (".mcap", ".db3")


def is_bag(path: Path) -> bool:
    """True for a rosbag2 folder or a single bag file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (
        path.is_file() and path.suffix.lower() in BAG_FILE_SUFFIXES)


def expand(paths: Sequence[str | Path]) -> list[Path]:
    """Bags and summary files named by ``paths``, folders expanded one level, in order."""
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise FileNotFoundError(f"measured data {p} not found.")
        if is_bag(p) or (p.is_file() and p.suffix.lower() in SUMMARY_SUFFIXES):
            out.append(p)
            continue
        if not p.is_dir():
            raise DataError(f"measured data {p}: not a bag, a bag folder or a summary "
                            f"({', '.join(SUMMARY_SUFFIXES)}).")
        inside = sorted(q for q in p.iterdir()
                        if is_bag(q) or (q.is_file() and q.suffix.lower() in SUMMARY_SUFFIXES))
        if not inside:
            raise DataError(f"measured data {p}: the folder holds no bags and no summary files.")
        out.extend(inside)
    return out


def load_one(path: Path, controlled: str = "auto") -> MeasuredExperiment:
    """One bag or summary as an experiment (``controlled``: 'auto', 'yes' or 'no')."""
    if path.is_file() and path.suffix.lower() in SUMMARY_SUFFIXES:
        try:
            return load_summary(path)
        except UnicodeDecodeError as exc:
            raise DataError(f"--measured {path}: not a text summary (byte {exc.object[exc.start]:#04x} "
                            f"at offset {exc.start} is not UTF-8)") from exc
    from aeroelastic_twin.bags.bagio import read_session

    session = read_session(path, require=("pitch", "airspeed"))
    ctl = None if controlled == "auto" else controlled == "yes"
    return experiment_from_session(session, controlled=ctl, name=path.name)


def load_campaign(paths: Sequence[str | Path], controlled: str = "auto",
                  name: str | None = None) -> MeasuredExperiment:
    """Every bag and summary named by ``paths`` (folders expanded) as one experiment."""
    if controlled not in ("auto", "yes", "no"):
        raise DataError(f"controlled = {controlled!r}: expected 'auto', 'yes' or 'no'.")
    files = expand(paths)
    parts = [load_one(p, controlled) for p in files]
    if name is None and len(files) > 1:
        name = files[0].parent.name if len({p.parent for p in files}) == 1 else "campaign"
    return merge_experiments(parts, name=name)
