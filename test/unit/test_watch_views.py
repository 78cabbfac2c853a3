"""The pure parts of ``sutton-rl watch``: a sweep folder's table and progress read while it fills in
(read-only), and the Foxglove layout (no ROS, no Foxglove)."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from tiny_sweep import run_tiny_sweep

from sutton_rl import contract
from sutton_rl.results.layout import layout, panel_sources, path_topic, path_value, recording_layout, write_layout
from sutton_rl.results.sweep_view import (
    PROGRESS_FIELDS,
    RateMeter,
    decode_table,
    encode_progress,
    load_folder_sweep,
    progress_data,
    sweep_table,
)
from sutton_rl.sweep.journal import JOURNAL_NAME


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return run_tiny_sweep(tmp_path_factory.mktemp("tiny"))


def _snapshot(folder):
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_table_of_a_finished_sweep_is_its_results(folder):
    before = _snapshot(folder)
    table = sweep_table(folder)
    assert _snapshot(folder) == before  # read-only: nothing written, no lock file made
    results = json.loads((folder / "results.json").read_text())
    assert table.done == table.total == 8 and table.runs == 2
    doc = json.loads(table.to_json())
    assert [(c["lambda"], c["alpha"], c["runs_done"]) for c in doc["cells"]] == \
        [(c["lam"], c["alpha"], c["runs"]) for c in results["cells"]]
    for got, want in zip(doc["cells"], results["cells"]):
        assert got["mean"] == pytest.approx(want["mean"], rel=0, abs=0) and got["status"] == want["status"]


@pytest.mark.parametrize("lines", [0, 1, 5])
def test_a_sweep_half_done_shows_the_runs_it_has(folder, tmp_path, lines):
    """The journal cut to its first ``lines`` runs (as while the sweep runs): those runs, those means."""
    part = tmp_path / "part"
    shutil.copytree(folder, part)
    text = (folder / JOURNAL_NAME).read_text().splitlines(keepends=True)
    kept = [json.loads(t) for t in text[1: 1 + lines]]
    (part / JOURNAL_NAME).write_text("".join(text[: 1 + lines]) + '{"torn', encoding="utf-8")  # a torn last line
    table = sweep_table(part)
    assert table.done == lines and table.total == 8
    for r in table.results:
        mine = [k for k in kept if k["cell"] == r.key]
        assert r.runs == len(mine)
        if mine:  # mountain car's measure: the mean over runs of each run's mean steps per trial
            assert r.mean == pytest.approx(float(np.mean([np.mean(k["steps"][:3]) for k in mine])))
        else:
            assert math.isnan(r.mean) and json.loads(table.to_json())["cells"][table.results.index(r)]["mean"] is None
    data = progress_data(table, 2.0)
    assert data.tolist()[:3] == [lines, 8, 2.0] and data[3] == pytest.approx((8 - lines) / 2.0)


def test_a_folder_without_a_sweep_is_refused_in_one_line(tmp_path):
    with pytest.raises(Exception, match="sweep.yaml does not exist") as exc:
        load_folder_sweep(tmp_path)
    assert "\n" not in str(exc.value)


def test_progress_rate_and_message():
    m = RateMeter()
    m.update(0.0, 0)
    assert math.isnan(m.rate)
    m.update(2.0, 4)
    m.update(3.0, 4)  # no new run: the rate is over the runs seen arrive
    assert m.rate == pytest.approx(2.0)
    dims, off, data = contract.decode_multiarray(encode_progress(np.array([4, 8, 2.0, 2.0])))
    assert dims == ((",".join(PROGRESS_FIELDS), 4, 4),) and off == 0 and data.tolist() == [4, 8, 2.0, 2.0]
    assert decode_table(contract.encode_string('{"a": 1}')) == {"a": 1}


def test_a_layout_has_a_panel_per_view_and_no_layout_is_empty(tmp_path):
    doc = layout(["/pair1", "/"], sweep=True)
    kinds = sorted(pid.split("!")[0] for pid in doc["configById"])
    assert kinds == ["Image", "Image", "Plot", "Plot", "Plot", "RawMessages", "RawMessages", "RawMessages",
                     "Table", "Table"]
    topics = {src.split(".")[0] for _, src in panel_sources(doc)}
    assert topics == {"/pair1/trial_summary", "/pair1/value_image_scaled", "/pair1/learning_curve", "/trial_summary",
                      "/value_image_scaled", "/learning_curve", "/sweep_table", "/sweep_progress"}
    # The value image in a colour map over the 16-bit scale (Foxglove's settings for 16UC1).
    image = doc["configById"]["Image!value_pair1"]["imageMode"]
    assert image == {"imageTopic": "/pair1/value_image_scaled", "colorMode": "colormap", "colorMap": "turbo",
                     "minValue": 0, "maxValue": contract.SCALED_MAX}

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(doc["configById"])  # every panel placed once
    with pytest.raises(ValueError, match="no panels"):
        layout([])
    out = write_layout(tmp_path / "l.json", doc)
    assert json.loads(out.read_text()) == doc


def test_a_recording_without_the_views_gets_no_layout(tmp_path):
    """A runner-style recording (trial topics only): refused, not an empty layout."""
    from mcap.writer import Writer

    from sutton_rl.mcap.metadata import message_definition

    path = tmp_path / "trials.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        sid = w.register_schema(contract.FLOAT64_MULTI_ARRAY, "ros2msg",
                                message_definition(contract.FLOAT64_MULTI_ARRAY).encode())
        cid = w.register_channel("/trial_summary", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=contract.encode_multiarray(np.zeros(8)))
        w.finish()
    with pytest.raises(ValueError, match="no pair with"):
        recording_layout([path])


def _views_recording(path, names):
    from mcap.writer import Writer

    from sutton_rl.mcap.metadata import message_definition

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        sids = {t: w.register_schema(t, "ros2msg", message_definition(t).encode())
                for t in (contract.FLOAT64_MULTI_ARRAY, contract.IMAGE)}
        for name in names:
            w.register_channel(f"/p/{name}", "cdr", sids[contract.TOPICS[name].type])
        w.finish()
    return path


def test_a_recording_made_before_the_scaled_image_gets_the_32_bit_one(tmp_path):
    new = _views_recording(tmp_path / "new.mcap", ["trial_summary", "learning_curve", "value_image",
                                                  "value_image_scaled"])
    old = _views_recording(tmp_path / "old.mcap", ["trial_summary", "learning_curve", "value_image"])
    assert recording_layout([new])["configById"]["Image!value_p"]["imageMode"]["imageTopic"] == "/p/value_image_scaled"
    mode = recording_layout([old])["configById"]["Image!value_p"]["imageMode"]
    assert mode == {"imageTopic": "/p/value_image"}  # no colour settings: they apply to 16-bit images only
    with pytest.raises(ValueError, match="no pair with"):
        recording_layout([_views_recording(tmp_path / "none.mcap", ["trial_summary", "learning_curve"])])


def test_a_message_path_names_its_topic_and_a_value_of_a_message():
    from types import SimpleNamespace

    topics = ["/p/trial_summary", "/p/trial", "/value_image"]
    assert path_topic("/p/trial_summary.data[2]", topics) == "/p/trial_summary"  # the longest, not /p/trial
    assert path_topic("/value_image", topics) == "/value_image"
    assert path_topic("/p/trial_summaryx.data", topics) is None
    msg = SimpleNamespace(data=[0.0, 3.0, 41.0], layout=SimpleNamespace(data_offset=0))
    assert path_value(msg, "/p/trial_summary.data[2]", "/p/trial_summary") == 41.0
    assert path_value(msg, "/p/trial_summary.layout.data_offset", "/p/trial_summary") == 0
    assert path_value(msg, "/p/trial_summary", "/p/trial_summary") is msg
    with pytest.raises(AttributeError):
        path_value(msg, "/p/trial_summary.nope", "/p/trial_summary")
    with pytest.raises(IndexError):
        path_value(msg, "/p/trial_summary.data[3]", "/p/trial_summary")
