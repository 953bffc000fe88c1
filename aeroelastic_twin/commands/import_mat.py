"""``aeroelastic-twin import-mat``: convert lab recordings (MAT or CSV) into rosbag2 sessions.

A mapping file (``--mapping``: a path, or a shipped name such as ``bristol_cbc`` or
``bristol_decay``, see config/mappings/) says which variables hold which signals, their
scales to SI units and the sample rate; ``lab_import`` documents the layout. Each input
file becomes one bag (``--out`` is the bag for one input, a folder of bags named after the
inputs for several; a quoted glob such as 'dir/*.mat' is expanded), or with ``--join`` all
inputs become one session, back to back in time (e.g. the CBC files of a speed sweep).
Topics written: encoder/pitch, plunge and tunnel/airspeed when the lab has those signals;
accelerometer/plunge only if it has an accelerometer channel (none is invented).

Invalid samples (NaN, stuck values outside the range, rails, spikes, wrap-around of
channels declared as angles) are masked and reported: a table row per file with the
masked fraction per channel, a warning per finding, and quality.yaml in each bag folder.
``--no-rule RULE`` turns a rule off (nan, wrap, stuck, rail, spike; repeatable).
"""
from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import-mat", help="convert lab MAT/CSV recordings into rosbag2 sessions",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", help="lab files (.mat or .csv), or quoted globs")
    p.add_argument("--mapping", required=True, help="mapping YAML (path or shipped name)")
    p.add_argument("--out", required=True, help="bag to create (one input or --join), else a folder")
    p.add_argument("--join", action="store_true", help="write all inputs as one session")
    p.add_argument("--no-rule", action="append", default=[], metavar="RULE",
                   help="turn a data-quality rule off: nan, wrap, stuck, rail, spike")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--namespace", default="", help="namespace pushed onto the sensor topics")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def expand_inputs(patterns: list[str]) -> list[Path]:
    """Paths as given, globs expanded (sorted); a glob matching nothing is an error."""
    from aeroelastic_twin.errors import UsageError

    out: list[Path] = []
    for p in patterns:
        if any(c in p for c in "*?[") and not Path(p).exists():
            hits = sorted(glob.glob(p))
            if not hits:
                raise UsageError(f"input {p!r}: the pattern matches no file")
            out.extend(Path(h) for h in hits)
        else:
            out.append(Path(p))
    return out


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.session.lab_import import import_recording, join_sessions, load_mapping
    from aeroelastic_twin.session.quality import QualityRules, write_sidecar

    mapping = load_mapping(args.mapping)
    if args.no_rule:
        QualityRules.without(args.no_rule)  # names checked
        mapping = replace(mapping, quality=replace(mapping.quality, **{r: False for r in args.no_rule}))
    inputs = expand_inputs(args.inputs)
    out = Path(args.out)
    single = args.join or len(inputs) == 1
    targets = [out] if single else [out / p.stem for p in inputs]
    if len({t.name for t in targets}) != len(targets):
        raise FileExistsError(f"two inputs share a file name; bags in {out} would collide")
    for t in targets:  # refuse before writing anything
        if t.exists():
            raise FileExistsError(f"{t} exists already; not writing over it")
    recs = [import_recording(p, mapping) for p in inputs]
    angles = sorted({a for r in recs for a in r.angles})
    summary = []
    if single:
        session = join_sessions([r.session for r in recs]) if len(recs) > 1 else recs[0].session
        n = bagio.write_session(out, session, storage=args.storage, namespace=args.namespace)
        quality = _joined_quality(recs)
        write_sidecar(out, quality, mapping.quality, angles, source=", ".join(map(str, inputs)))
        summary.append(_row(out, inputs, n, sorted({t for r in recs for t in r.topics}), recs))
    else:
        out.mkdir(parents=True, exist_ok=True)
        for p, r, t in zip(inputs, recs, targets):
            n = bagio.write_session(t, r.session, storage=args.storage, namespace=args.namespace)
            write_sidecar(t, r.quality, mapping.quality, angles, source=str(p))
            summary.append(_row(t, [p], n, list(r.topics), [r]))
    if args.json:
        print_json(summary)
    else:
        print(table_text(summary))
    for s in summary:
        for w in s["warnings"]:
            print(f"aeroelastic-twin import-mat: warning: {Path(s['bag']).name}: {w}", file=sys.stderr)
    return 0


def _joined_quality(recs: list) -> dict:
    """Reports of several files added up per topic (for --join)."""
    if len(recs) == 1:
        return recs[0].quality
    from aeroelastic_twin.session.quality import ChannelQuality

    out: dict[str, ChannelQuality] = {}
    for r in recs:
        for topic, q in r.quality.items():
            if topic not in out:
                out[topic] = replace_counts(q, q.counts, q.spans_s, q.samples)
                continue
            o = out[topic]
            counts = {k: o.counts.get(k, 0) + q.counts.get(k, 0) for k in {*o.counts, *q.counts}}
            out[topic] = replace_counts(o, counts, o.spans_s, o.samples + q.samples)
    return out


def replace_counts(q: Any, counts: dict, spans: list, samples: int) -> Any:
    from dataclasses import replace

    # spans of joined files are in each file's own time, so they are not kept
    return replace(q, counts=dict(counts), spans_s=list(spans) if samples == q.samples else [],
                   samples=samples, offset_removed=None, offset_kind="")


def _row(bag: Path, inputs: list[Path], messages: int, topics: list[str], recs: list) -> dict:
    quality = _joined_quality(recs)
    return {"bag": str(bag), "inputs": [str(p) for p in inputs], "messages": messages,
            "topics": topics, "metadata": [r.metadata for r in recs],
            "data_quality": {k: q.to_dict() for k, q in quality.items()},
            "warnings": [w for r in recs for w in r.warnings()]}


def table_text(summary: list[dict]) -> str:
    """One line per bag: messages, then per channel the masked percentage and rules hit."""
    topics = sorted({t for s in summary for t in s["data_quality"]})
    head = ["bag", "messages"] + [f"{t} masked" for t in topics] + ["findings"]
    rows = []
    for s in summary:
        q = s["data_quality"]
        cells = [Path(s["bag"]).name, str(s["messages"])]
        cells += [f"{100 * q[t]['fraction']:.2f} %" if t in q else "-" for t in topics]
        found = [f"{t.split('/')[-1]}:{k}={v}" for t in topics if t in q
                 for k, v in q[t]["counts"].items() if v]
        cells.append(", ".join(found) or "clean")
        rows.append(cells)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [head, *rows]]
    return "\n".join(lines)
