"""A bag written by our tools carries the rig it was made with (custom_data
``aeroelastic_twin.rig``, rosbag2 metadata version 9), so that ``analyse BAG`` runs the
model-based flutter margin without ``--config`` (issue 12).

References: the shipped config/abdelkefi2013.yaml (the rig read back must equal it, every
parameter), docs/model.md's checked linear flutter speed of that rig (U_f = 10.9019 m/s),
the same analysis with ``--config`` (the bag's rig must give its numbers to the digit),
and readers that share no code with our writer: Foxglove's ``mcap`` reader for the MCAP
``rosbag2`` metadata record, the stdlib ``sqlite3`` for the SQLite3 ``metadata`` table.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from aeroelastic_twin.bags import bagio
from aeroelastic_twin.cli import main
from aeroelastic_twin.physics.parameters import load_parameters, save_parameters

U_F = 10.9019  # docs/model.md, abdelkefi2013, unsteady aerodynamics


def _simulate(out: Path, schedule: str, *extra: str) -> Path:
    assert main(["simulate", "--config", "abdelkefi2013.yaml", "--schedule", schedule,
                 "--out", str(out), *extra]) == 0
    return out


def _model_based(doc: dict) -> dict:
    return next(m for m in doc["flutter_prediction"]["methods"] if m["method"] == "model-based")


def _set_stored_rig(bag: Path, value) -> None:
    """Replace the rig entry of a bag's metadata.yaml (what a damaged or hand-edited bag has)."""
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["custom_data"][bagio.RIG_KEY] = value
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Four 30 s dwells below U_f with plucks, written by the `simulate` command, analysed
    without --config and with --config naming the same rig under another name."""
    base = tmp_path_factory.mktemp("rig")
    bag = _simulate(base / "sweep", "steps:8,9,10,10.4:30", "--pluck-each-dwell", "0.002", "--seed", "3")
    same = save_parameters(load_parameters("abdelkefi2013.yaml").replace(name="same_rig"), base / "same.yaml")
    docs = {}
    for key, extra in (("from_bag", []), ("from_config", ["--config", str(same)])):
        out = base / f"analysis_{key}"
        assert main(["analyse", str(bag), "--out", str(out), "--no-plots", *extra]) == 0
        docs[key] = json.loads((out / "analysis.json").read_text())
    return {"path": bag, "base": base, **docs}


def test_analyse_without_config_runs_the_model_based_margin_with_the_bags_rig(sweep: dict) -> None:
    """Before, analyse without --config listed the model-based method unused ("no rig model
    given"); now it takes the rig the bag carries, and its numbers are those of --config."""
    doc, ref = sweep["from_bag"], sweep["from_config"]
    assert doc["rig_model"] == {"source": "bag", "name": "abdelkefi2013"}
    m, m_ref = _model_based(doc), _model_based(ref)
    assert m["used"] and "rig model from the bag (abdelkefi2013)" in m["reason"]
    assert m["flutter_speed_mps"] == m_ref["flutter_speed_mps"]  # to the digit
    assert (m["flutter_speed_low_mps"], m["flutter_speed_high_mps"]) == (
        m_ref["flutter_speed_low_mps"], m_ref["flutter_speed_high_mps"])
    assert doc["predicted_flutter_speed_mps"] == ref["predicted_flutter_speed_mps"]
    assert doc["model"]["flutter_speed_mps"] == pytest.approx(U_F, rel=1e-4)


def test_config_overrides_the_bags_rig_and_says_so(sweep: dict) -> None:
    rig = sweep["from_config"]["rig_model"]
    assert rig["source"] == "config" and rig["name"] == "same_rig" and rig["overrides_bag"] == "abdelkefi2013"
    reason = _model_based(sweep["from_config"])["reason"]
    assert "from --config" in reason and "overriding the bag's (abdelkefi2013)" in reason


def test_a_corrupt_stored_rig_is_reported_and_the_analysis_goes_on_without_the_model(
        sweep: dict, capsys: pytest.CaptureFixture[str]) -> None:
    bag = sweep["base"] / "corrupt"
    shutil.copytree(sweep["path"], bag)
    text = yaml.safe_dump(load_parameters("abdelkefi2013.yaml").replace(name="x").to_dict())
    _set_stored_rig(bag, text.replace("k_h: 895.1", "k_h: -895.1"))
    out = sweep["base"] / "analysis_corrupt"
    capsys.readouterr()
    assert main(["analyse", str(bag), "--out", str(out), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "custom_data aeroelastic_twin.rig (abdelkefi2013): rig.k_h = -895.1 N/m: must be positive" in err
    doc = json.loads((out / "analysis.json").read_text())
    assert doc["rig_model"]["source"] == "none" and doc["rig_model"]["unreadable"]
    m = _model_based(doc)
    assert not m["used"] and "rig.k_h = -895.1 N/m: must be positive" in m["reason"]
    # the data-driven methods ran as before
    assert [x["method"] for x in doc["flutter_prediction"]["methods"]] == [
        x["method"] for x in sweep["from_bag"]["flutter_prediction"]["methods"]]


@pytest.fixture(scope="module")
def short_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("rig_short")
    return {s: _simulate(base / s, "constant:9:3", "--storage", s) for s in bagio.STORAGES}


@pytest.mark.parametrize("storage", bagio.STORAGES)
def test_both_storages_round_trip_the_rig(short_bags: dict[str, Path], storage: str, tmp_path: Path) -> None:
    """metadata.yaml, the storage file's own copy (read by independent readers), a folder
    without metadata.yaml and the storage file alone all give back the shipped rig."""
    truth = load_parameters("abdelkefi2013.yaml")
    bag = short_bags[storage]
    assert bagio.bag_rig(bag) == (truth, "")
    custom = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert custom[bagio.RIG_NAME_KEY] == "abdelkefi2013"
    if storage == "mcap":
        from mcap.reader import make_reader

        with open(next(bag.glob("*.mcap")), "rb") as fh:
            (rec,) = [r for r in make_reader(fh).iter_metadata() if r.name == "rosbag2"]
        embedded = rec.metadata["serialized_metadata"]
    else:
        import sqlite3

        db = sqlite3.connect(next(bag.glob("*.db3")))
        ((version, embedded),) = db.execute("SELECT metadata_version, metadata FROM metadata").fetchall()
        db.close()
        assert version == 9
    assert yaml.safe_load(embedded)["rosbag2_bagfile_information"]["custom_data"] == custom
    copy = tmp_path / "no_metadata"
    shutil.copytree(bag, copy)
    (copy / "metadata.yaml").unlink()
    assert bagio.bag_rig(copy) == (truth, "")
    assert bagio.bag_rig(next(copy.glob("*.mcap" if storage == "mcap" else "*.db3"))) == (truth, "")


@pytest.mark.parametrize("value, reason", [
    ("rig: [b, a", "not valid YAML"),
    ("just text", "expected a mapping at the top level, got str"),
    (7, "= 7: expected the rig YAML as a string, got int"),
    ("NAN", "rig.k_h = nan N/m: must be a finite number."),
    ("NEG", "rig.m_T = -3.836 kg: must be positive."),
    ("MISSING", "missing rig key(s): k_a0 (N m/rad)"),
])
def test_an_unreadable_stored_rig_gives_a_one_line_reason(short_bags: dict[str, Path], tmp_path: Path,
                                                         value, reason: str) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(short_bags["mcap"], bag)
    good = yaml.safe_dump(load_parameters("abdelkefi2013.yaml").to_dict(), sort_keys=False)
    value = {"NAN": good.replace("k_h: 895.1", "k_h: .nan"), "NEG": good.replace("m_T: 3.836", "m_T: -3.836"),
             "MISSING": good.replace("  k_a0: 0.942\n", "")}.get(value, value)
    assert value != good
    _set_stored_rig(bag, value)
    params, why = bagio.bag_rig(bag)
    assert params is None and reason in why and "\n" not in why
    assert why.startswith(f"bag {bag}: custom_data aeroelastic_twin.rig (abdelkefi2013)")


def test_a_session_written_without_a_rig_carries_none(tmp_path: Path) -> None:
    """A lab import knows no rig (none is invented); write_session stores one when given."""
    from aeroelastic_twin.commands.analyse import choose_rig
    from aeroelastic_twin.session.data import SessionData

    session = bagio.read_session(_simulate(tmp_path / "sim", "constant:9:3"))
    bagio.write_session(tmp_path / "lab", SessionData.from_arrays(
        pitch=(session.pitch.t, session.pitch["alpha"], session.pitch["alpha_dot"])))
    assert bagio.bag_rig(tmp_path / "lab") == (None, "")
    params, record, note = choose_rig(tmp_path / "lab", None)
    assert params is None and record["source"] == "none" and "none stored in the bag" in note
    rig = load_parameters("bristol_model1.yaml")
    bagio.write_session(tmp_path / "with_rig", session, rig=rig, storage="sqlite3")
    assert bagio.bag_rig(tmp_path / "with_rig") == (rig, "")


def test_a_campaign_lists_each_bags_rig_and_warns_when_they_differ(short_bags: dict[str, Path],
                                                                   tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other"
    assert main(["simulate", "--config", "bristol_model1.yaml", "--schedule", "constant:9:3",
                 "--out", str(other)]) == 0
    out = tmp_path / "campaign"
    assert main(["analyse", str(short_bags["mcap"]), str(other), "--out", str(out), "--no-plots"]) == 0
    doc = json.loads((out / "campaign.json").read_text())
    assert doc["rig_models"] == [{"bag": "mcap", "source": "bag", "name": "abdelkefi2013"},
                                 {"bag": "other", "source": "bag", "name": "bristol_model1"}]
    assert doc["rig_warnings"] == ["the bags carry different rigs: abdelkefi2013 in mcap; bristol_model1 in other"]
    assert "the bags carry different rigs" in capsys.readouterr().err


def test_a_killed_recorders_mcap_bag_still_carries_its_rig(tmp_path: Path) -> None:
    """The rig also goes into an MCAP metadata record when the bag opens: a recorder killed
    before it closed the bag (no metadata.yaml, no summary, no footer) leaves it readable.
    The closed file indexes both records (Foxglove's reader, no code shared with ours)."""
    from mcap.reader import make_reader

    from aeroelastic_twin.interface import PITCH

    params = load_parameters("abdelkefi2013.yaml")
    bag = bagio.BagWriter(tmp_path / "live", rig=params).open()
    t = np.arange(200) * 1e-3
    bag.write_series(PITCH, bagio.stamps_ns(t), bagio.jointstate_cdr(t, "pitch", np.zeros(200), np.zeros(200)))
    bag.flush()
    killed = tmp_path / "killed"
    shutil.copytree(tmp_path / "live", killed)  # what a SIGKILL leaves: the file as flushed
    assert not (killed / "metadata.yaml").exists()
    assert bagio.bag_rig(killed) == (params, "")
    bag.close()
    with open(next((tmp_path / "live").glob("*.mcap")), "rb") as fh:
        names = [m.name for m in make_reader(fh).iter_metadata()]
    assert names == ["aeroelastic_twin", "rosbag2"]
    assert bagio.bag_rig(tmp_path / "live") == (params, "")
