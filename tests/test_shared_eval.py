"""Evaluations of one process share the model and its streams' clean outputs
(``sweep.share_eval_mb``), a fusion model's image features under misalignment, and a reference
whose sensor a corruption does not reach takes its clean cell's result: the records are those of
fresh, unshared jobs, byte for byte, and the memory kept stays within the budget."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionlab import experiment
from fusionlab.data.synthetic import SyntheticReader
from fusionlab.records import FILENAME, GROUND_TRUTH, PREDICTIONS
from fusionlab.train.shared_eval import (
    CLEAN,
    EVAL_INDEX,
    MB,
    SHARED,
    EvalShare,
    OutputStore,
    same_inputs,
    share_budget,
)

CELLS = ["none", "beams_reducing", "dark", "none"]  # clean fills; LiDAR / camera family reuse one stream


def _job(compose_cfg, out, corruption, *extra):
    rec = experiment.run(compose_cfg("experiment=smoke", "fusion=conv_se", f"corruption={corruption}",
                                     "corruption.severity=3", *extra), out)
    assert rec["status"] == "ok", rec.get("error")
    return rec


def _result(rec, out):
    """What the job wrote: its metrics and applied corruption, and the saved boxes."""
    written = json.loads((out / FILENAME).read_text())
    files = {name: (out / name).read_bytes() for name in (PREDICTIONS, GROUND_TRUTH)}
    return written["metrics"], written["applied"], files


def _fresh_state(compose_cfg):
    """No model, stream output or clean record kept from earlier tests."""
    SHARED.clear()
    CLEAN.forget()
    shutil.rmtree(Path(str(compose_cfg("experiment=smoke").paths.cache_dir)) / EVAL_INDEX, ignore_errors=True)


@pytest.mark.slow
def test_shared_jobs_in_one_process_give_the_fresh_jobs_results(compose_cfg, tmp_path):
    _fresh_state(compose_cfg)
    shared = [_result(_job(compose_cfg, tmp_path / f"s{i}", c), tmp_path / f"s{i}") for i, c in enumerate(CELLS)]
    assert SHARED.store is not None and SHARED.store.hits > 0  # the later cells did reuse outputs
    kept = SHARED.detector
    fresh = []
    for i, c in enumerate(CELLS):
        SHARED.clear()
        fresh.append(_result(_job(compose_cfg, tmp_path / f"f{i}", c, "sweep.share_eval_mb=0"), tmp_path / f"f{i}"))
        assert SHARED.store is None and SHARED.detector is None  # 0 keeps nothing
    assert shared == fresh  # metrics, applied (the seeded corruptions) and saved boxes, bit for bit
    assert shared[1][0] != shared[0][0] and shared[2][0] != shared[0][0]  # the families did act
    assert kept is not None and kept.camera.__class__.__name__ != "MemoStream"  # restored after each job


class Twice(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, x):
        self.calls += 1
        return 2 * x


def _memo_run(share, det, x, admit):
    with share.memoized(det, admit=admit), torch.inference_mode():
        return det.camera(x)


def _detector():
    det = torch.nn.Module()
    det.camera, det.lidar = Twice(), None
    return det


def test_outputs_are_reused_only_for_identical_inputs_and_admitted_only_by_clean_jobs(tmp_path):
    ckpt = tmp_path / "model.ckpt"
    ckpt.write_bytes(b"weights")
    share = EvalShare()
    det = share.detector_for(ckpt, {"fusion": "x"}, _detector, 1 * MB)
    x = torch.arange(6.0).reshape(2, 3)
    _memo_run(share, det, x, admit=False)                   # a corrupted job: nothing kept
    assert share.store.bytes == 0
    _memo_run(share, det, x, admit=True)                    # a clean job keeps its outputs
    assert share.store.bytes == x.numel() * 4 and det.camera.calls == 2
    out = _memo_run(share, det, x.clone(), admit=False)     # same bytes: reused
    assert det.camera.calls == 2 and torch.equal(out, 2 * x)
    y = x.clone()
    y[0, 0] = 0.5
    assert torch.equal(_memo_run(share, det, y, admit=False), 2 * y) and det.camera.calls == 3
    with torch.inference_mode():
        out.add_(1)                                         # a caller writing into a reused output
    assert torch.equal(_memo_run(share, det, x, admit=False), 2 * x)
    assert torch.equal(det.camera(x), 2 * x) and det.camera.calls == 4  # outside inference mode: runs
    with share.memoized(det, admit=False, changed=("camera",)):
        assert isinstance(det.camera, Twice)                # a stream the corruption changes runs as is


def test_memory_stays_within_the_budget_and_one_model_is_kept(tmp_path):
    store = OutputStore(max_bytes=100)
    store.admit = True
    store.put(("a",), torch.ones(20))                       # 80 bytes (no zeros: kept dense)
    store.put(("b",), torch.ones(20))                       # would make 160: refused
    assert list(store.entries) == [("a",)] and store.bytes == 80
    assert store.refused_bytes == 80 and store.shortfall_mb() == 1  # what a budget would need more
    a, b = tmp_path / "a.ckpt", tmp_path / "b.ckpt"
    a.write_bytes(b"A")
    b.write_bytes(b"B")
    share = EvalShare()
    first = share.detector_for(a, {}, _detector, MB)
    assert share.detector_for(a, {}, _detector, MB) is first
    assert share.detector_for(a, {"backbone": "other"}, _detector, MB) is not first  # built otherwise
    second = share.detector_for(b, {}, _detector, MB)
    assert second is not first and share.detector is second  # the previous model is dropped
    again = share.detector_for(a, {}, _detector, MB)
    a.write_bytes(b"changed")                                 # same path, other weights
    assert share.detector_for(a, {}, _detector, MB) is not again


@pytest.mark.parametrize("value", [-1, 1.5, "big", True])
def test_a_bad_budget_is_one_line_naming_the_key(compose_cfg, value):
    with pytest.raises(ValueError, match=r"sweep\.share_eval_mb must be an integer >= 0") as err:
        experiment.validate_config(compose_cfg("experiment=smoke", f"sweep.share_eval_mb={value}"))
    assert "\n" not in str(err.value)
    assert share_budget(0) == 0 and share_budget(2) == 2 * MB


# ---------------------------------------------------------------------------------------------
# a grid: references, a fusion model, corruptions of each sensor

METHODS = ["lidar_only", "camera_only", "conv_se"]
GRID = ["none", "rot3", "dark", "beams_reducing"]  # clean, calibration, camera, LiDAR
DERIVED = {("lidar_only", "rot3"), ("lidar_only", "dark"), ("camera_only", "beams_reducing")}


def _cell(compose_cfg, out, method, corruption, *extra):
    severity = ["corruption.severity=3"] if corruption in ("dark", "beams_reducing") else []
    rec = experiment.run(compose_cfg("experiment=smoke", f"fusion={method}", f"corruption={corruption}",
                                     *severity, *extra), out)
    assert rec["status"] == "ok", rec.get("error")
    # what the job wrote, but how long it took, how the sweep ran, where the result came from and
    # whether this job trained its model or found it cached
    written = json.loads((out / FILENAME).read_text())
    written["config"].pop("sweep")
    for key in ("timing", "derived_from", "trained"):
        written.pop(key, None)
    files = {name: (out / name).read_bytes() for name in (PREDICTIONS, GROUND_TRUTH)}
    return rec, (written, files)


@pytest.mark.slow
def test_a_grids_shared_derived_and_unshared_records_are_the_same(compose_cfg, tmp_path):
    """The grid in order (each model's clean cell first), shared: the references' unreached cells
    are derived from their clean cell, the fusion model's misaligned cell reuses its image
    features and LiDAR stream; every record and saved box equals the unshared job's, bit for
    bit. A derived cell whose source is gone is evaluated."""
    own = tmp_path / "outputs"  # a cache of its own: another worker's clean record is no source

    def cfg(*overrides):
        return compose_cfg(f"paths.output_dir={own}", *overrides)

    _fresh_state(cfg)
    shared, records = {}, {}
    for method in METHODS:
        for c in GRID:
            out = tmp_path / "shared" / f"{method}-{c}"
            records[method, c], shared[method, c] = _cell(cfg, out, method, c)
            if (method, c) == ("conv_se", "rot3"):  # the misaligned cell ran the camera's view
                hits = SHARED.store.hits_by            # transform on reused image features
                assert hits["CameraStream.image_features"] > 0 and hits["lidar"] > 0
                assert hits["camera"] == 0
    for (method, c), rec in records.items():
        derived = rec.get("derived_from")
        assert (derived is not None) == ((method, c) in DERIVED), (method, c, derived)
        if derived:  # names its source, whose metrics and boxes it carries
            source = (tmp_path / "shared" / f"{method}-{c}" / derived["record"]).resolve()
            assert source == (tmp_path / "shared" / f"{method}-none").resolve()
            assert derived["corruption"] == "none"
            assert json.loads((source / FILENAME).read_text())["metrics"] == rec["metrics"]
    assert records["lidar_only", "rot3"]["applied"]["misaligned_samples"] > 0  # its own corruption
    unshared = {}
    for method in METHODS:
        for c in GRID:
            SHARED.clear()
            out = tmp_path / "unshared" / f"{method}-{c}"
            rec, unshared[method, c] = _cell(cfg, out, method, c, "sweep.share_eval_mb=0")
            assert "derived_from" not in rec
    assert shared == unshared  # records (metrics, applied, ...) and saved boxes, bit for bit
    metrics = {cell: written["metrics"] for cell, (written, _) in shared.items()}
    assert metrics["lidar_only", "rot3"] == metrics["lidar_only", "none"]
    assert metrics["conv_se", "rot3"] != metrics["conv_se", "none"]  # misalignment did act
    # the source deleted: the cell is evaluated, to the same result
    shutil.rmtree(tmp_path / "shared" / "lidar_only-none")
    rec, again = _cell(cfg, tmp_path / "again", "lidar_only", "rot3")
    assert "derived_from" not in rec and again == unshared["lidar_only", "rot3"]


def test_inputs_are_the_same_only_where_the_model_reads_nothing_that_changed():
    """The check a derived cell makes on every sample: the labels, and the sensors the model
    reads, byte for byte."""
    clean = SyntheticReader(splits={"val": 1}).load("synthetic-val-000000")
    sweep = clean.sweeps[0]
    moved = dataclasses.replace(clean, sweeps=(dataclasses.replace(sweep, points=sweep.points + 1),
                                               *clean.sweeps[1:]))
    darker = dataclasses.replace(clean, images=clean.images // 2)
    shifted = dataclasses.replace(clean, lidar2cam=clean.lidar2cam + 0.01)
    relabelled = dataclasses.replace(clean, boxes=dataclasses.replace(
        clean.boxes, num_pts=np.zeros_like(clean.boxes.num_pts)))
    lidar, camera = frozenset({"lidar"}), frozenset({"camera", "calibration"})
    assert same_inputs(clean, dataclasses.replace(clean), lidar | camera)
    assert not same_inputs(clean, moved, lidar) and same_inputs(clean, moved, camera)
    assert same_inputs(clean, darker, lidar) and not same_inputs(clean, darker, camera)
    assert same_inputs(clean, shifted, lidar) and not same_inputs(clean, shifted, camera)
    assert not same_inputs(clean, relabelled, lidar)


def test_a_clean_record_is_found_across_processes_only_at_a_commit_without_local_changes(tmp_path):
    """The cache's index names a clean evaluation for later processes when its commit is the
    code that ran (no local changes); this process always finds its own."""
    from fusionlab.records import JobRecord
    from fusionlab.train.shared_eval import CleanRecords, clean_key

    config = {"corruption": {"name": "none"}, "fusion": {"name": "lidar_only"}, "seed": 0}
    index = tmp_path / EVAL_INDEX
    key = clean_key(config, "f" * 64)
    for commit, across in (("abc123", True), ("abc123-dirty", False)):
        shutil.rmtree(index, ignore_errors=True)
        record = JobRecord(status="ok", choices={}, git_commit=commit, config=config,
                           lineage={"model": "f" * 64})
        here = CleanRecords()
        here.remember(record, tmp_path / "job", index)
        assert here.candidates(key, index, commit) == [(tmp_path / "job").resolve()]
        assert CleanRecords().candidates(key, index, commit) == ([(tmp_path / "job").resolve()] if across else [])
    corrupted = JobRecord(status="ok", choices={}, git_commit="abc123", lineage={"model": "f" * 64},
                          config={**config, "corruption": {"name": "rot3", "misalign": {"rot": 3.0}}})
    other = CleanRecords()
    other.remember(corrupted, tmp_path / "rot3", index)  # not clean: never a source
    assert other.local == {}


def test_a_mostly_zero_output_is_kept_in_less_memory_and_comes_back_bit_for_bit():
    """A ReLU map is kept as its nonzero words: about half the bytes, and the same bits (-0.0 and
    a NaN included) in the same memory layout when it comes back."""
    torch.manual_seed(0)
    store = OutputStore(max_bytes=1 << 30)
    store.admit = True
    maps = {"channels_last": torch.relu(torch.randn(2, 8, 16, 16)).contiguous(memory_format=torch.channels_last),
            "contiguous": torch.relu(torch.randn(3, 5, 7)), "dense": torch.randn(4, 4)}
    for name, x in maps.items():
        flat = x.permute(0, 2, 3, 1).reshape(-1) if name == "channels_last" else x.view(-1)
        flat[1], flat[2] = -0.0, float("nan")
        store.put((name,), x)
    dense = sum(x.numel() * 4 for x in maps.values())
    assert store.bytes < 0.7 * dense and store.bytes > 4 * maps["dense"].numel()
    for name, x in maps.items():
        y = store.get((name,))
        assert y.shape == x.shape and y.stride() == x.stride()
        assert torch.equal(y.view(torch.int32), x.view(torch.int32)) if name != "channels_last" else \
            torch.equal(y.permute(0, 2, 3, 1).reshape(-1).view(torch.int32),
                        x.permute(0, 2, 3, 1).reshape(-1).view(torch.int32))
        y.add_(1)  # a caller writing into it leaves the stored output as it was
    assert torch.equal(store.get(("contiguous",)).view(torch.int32), maps["contiguous"].view(torch.int32))
