"""Evaluations of one process share the model and its streams' clean outputs
(``sweep.share_eval_mb``): the results are those of fresh, unshared jobs, byte for byte, and the
memory kept stays within the budget."""

from __future__ import annotations

import pytest
import torch

from fusionlab import experiment
from fusionlab.records import GROUND_TRUTH, PREDICTIONS
from fusionlab.train.shared_eval import MB, SHARED, EvalShare, OutputStore, share_budget

CELLS = ["none", "beams_reducing", "dark", "none"]  # clean fills; LiDAR / camera family reuse one stream


def _job(compose_cfg, out, corruption, *extra):
    rec = experiment.run(compose_cfg("experiment=smoke", "fusion=conv_se", f"corruption={corruption}",
                                     "corruption.severity=3", *extra), out)
    assert rec["status"] == "ok", rec.get("error")
    return rec


def _result(rec, out):
    files = {name: (out / name).read_bytes() for name in (PREDICTIONS, GROUND_TRUTH)}
    return rec["metrics"], rec["applied"], files


@pytest.mark.slow
def test_shared_jobs_in_one_process_give_the_fresh_jobs_results(compose_cfg, tmp_path):
    SHARED.clear()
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
    store.put(("a",), torch.zeros(20))                      # 80 bytes
    store.put(("b",), torch.zeros(20))                      # would make 160: refused
    assert list(store.entries) == [("a",)] and store.bytes == 80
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
