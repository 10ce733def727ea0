"""One job end to end at smoke size: every fusion step trains, evaluates and logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import run_cli

FUSIONS = ["add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "lidar_only", "camera_only"]


def event_tags(logdir: Path) -> dict[str, set[str]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: dict[str, set[str]] = {"scalars": set(), "images": set(), "tensors": set()}
    for events in logdir.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events.parent), size_guidance={"images": 0, "scalars": 0, "tensors": 0})
        acc.Reload()
        for kind in tags:
            tags[kind].update(acc.Tags().get(kind, []))
    return tags


def hparams_plugin_tags(logdir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    found: set[str] = set()
    for events in logdir.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events.parent))
        acc.Reload()
        try:
            found.update(acc.PluginTagToContent("hparams"))
        except KeyError:
            pass
    return found


@pytest.fixture(scope="module")
def all_fusions(tmp_path_factory):
    """One multirun over every fusion step (one subprocess; the stream models train once)."""
    out = tmp_path_factory.mktemp("fusions")
    sweep = out / "sweep"
    run_cli(["-m", "experiment=smoke", f"fusion={','.join(FUSIONS)}", f"hydra.sweep.dir={sweep}"], out)
    records = {}
    for path in sweep.glob("*/metrics.json"):
        rec = json.loads(path.read_text())
        records[rec["choices"]["fusion"]] = (rec, path.parent)
    return records


@pytest.mark.slow
@pytest.mark.parametrize("fusion", FUSIONS)
def test_every_fusion_writes_metrics(all_fusions, fusion):
    rec, job = all_fusions[fusion]
    assert rec["status"] == "ok", rec.get("error")
    assert set(rec["choices"]) >= {"data", "backbone", "fusion", "corruption", "augment", "seed"}
    m = rec["metrics"]
    for key in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class"):
        assert key in m
    assert 0.0 <= m["mAP"] <= 1.0 and rec["num_val_samples"] == 4
    assert rec["git_commit"] and rec["config"]["fusion"]["name"] == fusion
    t = rec["timing"]  # wall-clock times travel with the record (mtimes do not survive git)
    assert t["started_at"] <= t["finished_at"] <= (job / "metrics.json").stat().st_mtime + 1
    assert t["finished_at"] - t["started_at"] >= t["total_s"] - 1


@pytest.mark.slow
def test_records_name_the_weights_and_the_streams_under_them(all_fusions):
    """A fusion record's streams are the weights the stream records evaluated, so a pairing by
    seed can tell one stream set from another."""
    streams = {name: all_fusions[name][0]["lineage"]["model"] for name in ("lidar_only", "camera_only")}
    assert all_fusions["lidar_only"][0]["lineage"]["streams"] == {"lidar_only": streams["lidar_only"]}
    for fusion in ("conv_se", "ours", "add"):
        rec, _ = all_fusions[fusion]
        assert rec["lineage"]["streams"] == streams
        info = json.loads((Path(rec["checkpoint"]).parent / "train.json").read_text())
        assert info["streams"] == streams
        assert rec["lineage"]["model"] not in streams.values()


@pytest.mark.slow
@pytest.mark.parametrize("fusion", ["ours", "lidar_only"])
def test_tensorboard_tags(all_fusions, fusion):
    rec, job = all_fusions[fusion]
    # training curves live in the job that trained the model (a sweep trains each model once)
    key = Path(rec["checkpoint"]).parent.name
    train_dirs = list(job.parent.glob(f"*/tb/train_{key}"))
    assert len(train_dirs) == 1, train_dirs
    train = event_tags(train_dirs[0])["scalars"]
    assert {"val/mAP", "val/NDS", "lr", "loss/total_step"} <= train, train
    assert any(t.startswith("loss/heatmap") for t in train)
    assert any(t.startswith("val_AP/") for t in train)
    tags = event_tags(job / "tb")
    scalars = tags["scalars"]
    assert {"val/mAP", "val/NDS"} <= scalars
    assert any(t.startswith("bev/") for t in tags["images"]), tags["images"]
    if fusion == "ours":
        assert any(t.startswith("camera/") for t in tags["images"])
        assert any(t.startswith("features/") for t in tags["images"])
    assert {"hp/mAP", "hp/NDS"} <= scalars
    assert hparams_plugin_tags(job / "tb"), "no HParams session in the job's tb/"


@pytest.mark.slow
def test_eval_mode_and_refusal(all_fusions, tmp_path):
    rec, _ = all_fusions["conv_se"]
    ckpt = rec["checkpoint"]
    proc = run_cli(["experiment=smoke", "fusion=conv_se", "mode=eval", f"ckpt={ckpt}", "corruption=rot3",
                    f"hydra.run.dir={tmp_path / 'eval'}"], tmp_path)
    out = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert out["status"] == "ok" and out["trained"] == [] and out["applied"]["rot_deg_mean"] > 0
    bad = run_cli(["experiment=smoke", "fusion=ours", "mode=eval", f"ckpt={ckpt}",
                   f"hydra.run.dir={tmp_path / 'bad'}"], tmp_path, check=False)
    assert bad.returncode != 0
    failed = json.loads((tmp_path / "bad" / "metrics.json").read_text())
    assert failed["status"] == "failed" and "fusion" in failed["error"]
    assert failed["timing"]["started_at"] <= failed["timing"]["finished_at"]
    assert proc.returncode == 0


@pytest.mark.slow
def test_saved_predictions_rescore_to_the_record_exactly(all_fusions, tmp_path):
    """The boxes beside metrics.json give its numbers again without the model, bit for bit, by
    Python and by python -m fusionlab.eval; another class range scores them differently."""
    import subprocess
    import sys

    from fusionlab.analysis.rescore import rescore
    from fusionlab.utils import strict_json

    rec, job = all_fusions["conv_se"]
    saved = rec["predictions"]
    assert saved["gt"] == "gt.json.gz" and saved["pred"] == "predictions.json.gz"
    assert saved["bytes"] == sum((job / saved[k]).stat().st_size for k in ("gt", "pred"))
    assert saved["metric"]["name"] == "synthetic48" and saved["mAP_key"] == "mAP"
    again = json.loads(json.dumps(strict_json(rescore(job))))
    assert again == rec["metrics"]  # every number, per class and the error breakdown included
    out = tmp_path / "m.json"
    proc = subprocess.run([sys.executable, "-m", "fusionlab.eval", "--gt", str(job / "gt.json.gz"),
                           "--pred", str(job / "predictions.json.gz"), "--preset", "synthetic48",
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    cli = json.loads(out.read_text())
    assert (cli["mAP"], cli["NDS"], cli["per_class"]) == (rec["metrics"]["mAP"], rec["metrics"]["NDS"],
                                                         rec["metrics"]["per_class"])
    near = rescore(job, ranges=["car=5", "truck=5", "pedestrian=5", "bicycle=5", "traffic_cone=5",
                                "barrier=5"])
    assert near["num_gt"] < again["num_gt"]


@pytest.mark.slow
def test_eval_mode_saves_predictions(all_fusions, tmp_path):
    rec, _ = all_fusions["lidar_only"]
    run_cli(["experiment=smoke", "mode=eval", f"ckpt={rec['checkpoint']}", "corruption=points50",
             f"hydra.run.dir={tmp_path / 'eval'}"], tmp_path)
    out = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert out["status"] == "ok" and (tmp_path / "eval" / out["predictions"]["pred"]).is_file()
