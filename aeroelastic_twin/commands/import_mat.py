"""``aeroelastic-twin import-mat``: convert lab recordings (MAT or CSV) into rosbag2 sessions.

A mapping file (``--mapping``: a path, or a shipped name such as ``bristol_cbc`` or
``bristol_decay``, see config/mappings/) says which variables hold which signals, their
scales to SI units and the sample rate; ``lab_import`` documents the layout. Each input
file becomes one bag (``--out`` is the bag for one input, a folder of bags named after the
inputs for several), or with ``--join`` all inputs become one session, back to back in time
(e.g. the CBC files of a speed sweep). Topics written: encoder/pitch, plunge and
tunnel/airspeed when the lab has those signals; accelerometer/plunge only if it has an
accelerometer channel (none is invented).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import-mat", help="convert lab MAT/CSV recordings into rosbag2 sessions",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", help="lab files (.mat or .csv)")
    p.add_argument("--mapping", required=True, help="mapping YAML (path or shipped name)")
    p.add_argument("--out", required=True, help="bag to create (one input or --join), else a folder")
    p.add_argument("--join", action="store_true", help="write all inputs as one session")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--namespace", default="", help="namespace pushed onto the sensor topics")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.session.lab_import import import_recording, join_sessions, load_mapping

    mapping = load_mapping(args.mapping)
    inputs = [Path(p) for p in args.inputs]
    out = Path(args.out)
    single = args.join or len(inputs) == 1
    targets = [out] if single else [out / p.stem for p in inputs]
    for t in targets:  # refuse before writing anything
        if t.exists():
            raise FileExistsError(f"{t} exists already; not writing over it")
    recs = [import_recording(p, mapping) for p in inputs]
    summary = []
    if single:
        session = join_sessions([r.session for r in recs]) if len(recs) > 1 else recs[0].session
        n = bagio.write_session(out, session, storage=args.storage, namespace=args.namespace)
        summary.append({"bag": str(out), "inputs": [str(p) for p in inputs], "messages": n,
                        "topics": sorted({t for r in recs for t in r.topics}),
                        "metadata": [r.metadata for r in recs]})
    else:
        out.mkdir(parents=True, exist_ok=True)
        for p, r, t in zip(inputs, recs, targets):
            n = bagio.write_session(t, r.session, storage=args.storage, namespace=args.namespace)
            summary.append({"bag": str(t), "inputs": [str(p)], "messages": n,
                            "topics": list(r.topics), "metadata": [r.metadata]})
    if args.json:
        print_json(summary)
    else:
        for s in summary:
            print(f"wrote {s['messages']} messages ({', '.join(s['topics'])}) to {s['bag']}")
    return 0
