"""The job-record schema on its own: strict JSON out, refusals in one line (a real job: test_faults)."""

from __future__ import annotations

import json
import math

import pytest

from fusionlab.records import JobRecord, RecordError


def test_write_is_strict_json_and_reads_back(tmp_path):
    rec = JobRecord("ok", {"fusion": "ours", "seed": 0}, "abc", {"fusion": {"name": "ours"}},
                    metrics={"mAP": math.nan, "NDS": 0.5, "per_class": {"car": {"AP": 0.25}}},
                    timing={"total_s": math.inf})
    path = rec.write(tmp_path)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    assert doc["metrics"]["mAP"] is None and doc["timing"]["total_s"] is None
    assert "error" not in doc and "trained" not in doc  # fields a job did not reach are left out
    back = JobRecord.read(tmp_path)
    assert back.metric_values() == {"mAP": None, "NDS": 0.5} and back.class_ap() == {"car": 0.25}


@pytest.mark.parametrize("doc,message", [
    ([], "top level is not an object"),
    ({"status": "ok", "choices": {}}, "no git_commit, config"),
    ({"status": "done", "choices": {}, "git_commit": "", "config": {}}, "status must be one of"),
    ({"status": "ok", "choices": {}, "git_commit": "", "config": {}, "trained": "x"},
     "field 'trained' must be list"),
])
def test_what_is_not_a_record_is_refused_naming_why(tmp_path, doc, message):
    (tmp_path / "metrics.json").write_text(json.dumps(doc))
    with pytest.raises(RecordError, match=message):
        JobRecord.read(tmp_path)


def test_keys_outside_the_schema_are_ignored_and_half_files_refused(tmp_path):
    doc = {"status": "failed", "choices": {}, "git_commit": "", "config": {}, "error": "E",
           "from_a_newer_writer": 1}
    assert JobRecord.from_json(doc).to_json() == {k: v for k, v in doc.items() if k != "from_a_newer_writer"}
    (tmp_path / "metrics.json").write_text('{"status": "ok", "metr')
    with pytest.raises(RecordError):
        JobRecord.read(tmp_path)
