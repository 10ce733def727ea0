"""The ablation sections on hand-made sweeps: variants told apart by their records'
config, each against its reference row by seed, and the range check of the misalignment grid."""

from __future__ import annotations

import json
from pathlib import Path

from test_analysis_results import good_world, make_sweep

from fusionlab.analysis import claims as judge
from fusionlab.analysis.ablation import ABLATIONS, ablation_section, load_ablations
from fusionlab.analysis.cli import main as analysis_main

AUG = {"name": "last_epoch_noise", "epochs": 1, "lr": None, "misalign": {"trans": 0.1, "rot": 1.0}}
SEED_OFFSETS = (-0.5, 0.0, 0.5)


def reference_sweeps(tmp: Path) -> list[Path]:
    """The misalignment grid at seeds 0-2: ours keeps 92.5 % at rot3, conv_se 85 %."""
    w = good_world()["misalignment"]
    return [make_sweep(tmp / f"mis{s}", "misalignment", w, s, off) for s, off in enumerate(SEED_OFFSETS)]


def ablation_sweep(root: Path, method: str, config: dict, maps: dict[str, float], seeds=(0, 1, 2),
                   noise: dict | None = None, streams: dict | None = None) -> Path:
    """One variant's jobs at clean, rot3 and trans100; ``noise[seed]`` adds points to its rot3;
    ``streams``: the records' lineage names these streams (records without it name none)."""
    root.mkdir(parents=True)
    (root / "multirun.yaml").write_text(json.dumps({"hydra": {"overrides": {"task": [f"method={method}"]}}}))
    fusion, augment = (method[:-4], "last_epoch_noise") if method.endswith("_aug") else (method, "none")
    for seed in seeds:
        for corruption, value in maps.items():
            job = root / f"{seed}_{corruption}"
            (job / ".hydra").mkdir(parents=True)
            (job / ".hydra" / "overrides.yaml").write_text(
                f"- method={method}\n- corruption={corruption}\n- seed={seed}\n")
            extra = (noise or {}).get(seed, 0.0) if corruption == "rot3" else 0.0
            mAP = (value + SEED_OFFSETS[seed] + extra) / 100
            (job / "metrics.json").write_text(json.dumps({
                "status": "ok", "git_commit": "abc123", "config": config, "metrics": {"mAP": mAP, "NDS": mAP},
                "choices": {"data": "synthetic", "backbone": "small", "fusion": fusion,
                            "corruption": corruption, "augment": augment, "seed": seed},
                **({"lineage": {"model": f"{method}{seed}", "streams": streams}} if streams else {})}))
    return root


def test_a_variant_that_keeps_more_is_more_robust_and_defaults_are_not_labelled(tmp_path):
    ref = judge.load_grid("misalignment", reference_sweeps(tmp_path))
    ours = good_world()["misalignment"]
    clean = ours[("ours", "none")]
    # noise in 3 epochs: the same clean mAP, half ours' loss at both cells; a larger lr: worse
    three = ablation_sweep(tmp_path / "e3", "ours_aug", {"augment": {**AUG, "epochs": 3}},
                           {"none": clean, "rot3": clean * (1 - 0.0375), "trans100": clean * (1 - 0.05)})
    lr = ablation_sweep(tmp_path / "lr", "ours_aug", {"augment": {**AUG, "lr": 1e-4}},
                        {"none": clean, "rot3": clean * (1 - 0.2), "trans100": clean * (1 - 0.15)})
    text = "\n".join(ablation_section(ABLATIONS["augmentation"],
                                      judge.load_grid("ablation augmentation", [three, lr]), [ref]))
    assert "| ours + aug (augment.epochs=3) | " in text and "| ours + aug (augment.lr=0.0001) | " in text
    assert "| ours + aug | " in text  # the grid's own ours + aug: every key at its default
    assert "ours + aug (augment.epochs=3) vs ours, rot3:" in text
    lines = {line.split(":")[0]: line for line in text.splitlines() if line.startswith("- ")}
    assert lines["- ours + aug (augment.epochs=3) vs ours, rot3"].endswith("**more robust**")
    assert lines["- ours + aug (augment.lr=0.0001) vs ours, trans100"].endswith("**less robust**")
    assert "paired over 3 seeds" in lines["- ours + aug (augment.epochs=3) vs ours, rot3"]
    answer = next(line for line in text.splitlines() if line.startswith("**Answer**"))
    assert "at both rot3 and trans100: ours + aug, ours + aug (augment.epochs=3);" in answer
    assert "less robust in at least one: ours + aug (augment.lr=0.0001)" in answer


def test_seed_noise_the_pairs_do_not_cancel_leaves_it_undecided(tmp_path):
    ref = judge.load_grid("misalignment", reference_sweeps(tmp_path))
    clean = good_world()["misalignment"][("conv_se", "none")]
    unfrozen = ablation_sweep(tmp_path / "uf", "conv_se", {"schedule": {"freeze_camera": False}},
                              {"none": clean, "rot3": clean * (1 - 0.14), "trans100": clean * (1 - 0.2)},
                              noise={0: -6.0, 1: 5.0, 2: -1.0})
    text = "\n".join(ablation_section(ABLATIONS["frozen_camera"],
                                      judge.load_grid("ablation frozen_camera", [unfrozen]), [ref]))
    line = next(x for x in text.splitlines() if x.startswith("- conv_se (schedule.freeze_camera=False) vs conv_se, rot3"))
    assert line.endswith("**undecided**")
    assert "ours + aug" not in text  # the frozen-camera ablation compares plain steps only
    assert "no variant is decisively more robust" in text


def test_the_clean_cell_says_what_the_variant_gains_before_any_corruption(tmp_path):
    """A camera trained with the fusion step: 2 points more clean mAP at every seed, the same
    share of it lost at rot3 and trans100: higher clean mAP, decided, and no more robust."""
    ref = judge.load_grid("misalignment", reference_sweeps(tmp_path))
    w = good_world()["misalignment"]
    clean, rot3, trans = (w[("conv_se", c)] for c in ("none", "rot3", "trans100"))
    unfrozen = ablation_sweep(tmp_path / "uf", "conv_se", {"schedule": {"freeze_camera": False}},
                              {"none": clean + 2, "rot3": rot3 + 2 * rot3 / clean,
                               "trans100": trans + 2 * trans / clean})
    text = "\n".join(ablation_section(ABLATIONS["frozen_camera"],
                                      judge.load_grid("ablation frozen_camera", [unfrozen]), [ref]))
    lines = {line.split(":")[0]: line for line in text.splitlines() if line.startswith("- ")}
    clean_line = lines["- conv_se (schedule.freeze_camera=False) vs conv_se, none"]
    assert clean_line.startswith("- conv_se (schedule.freeze_camera=False) vs conv_se, none: mAP +2.00 (paired over 3 seeds")
    assert clean_line.endswith("**higher clean mAP**") and "drop" not in clean_line
    assert lines["- conv_se (schedule.freeze_camera=False) vs conv_se, rot3"].endswith("**undecided**")
    answer = next(line for line in text.splitlines() if line.startswith("**Answer**"))
    assert answer == ("**Answer** (at this seed count): no variant is decisively more robust than its "
                      "reference at both rot3 and trans100; decisively higher clean mAP: "
                      "conv_se (schedule.freeze_camera=False).")


def test_a_seed_retrained_on_other_streams_is_another_replicate_not_a_pair(tmp_path):
    """The grid's ours at seed 0 rests on unnamed streams, as does an older variant (lr) beside
    it; the ablation retrains ours at seed 0 on streams S for a new variant (3 epochs). Each
    variant pairs with the reference on its own streams, and both seed-0 rows of ours count."""
    ref = judge.load_grid("misalignment", reference_sweeps(tmp_path))
    w = good_world()["misalignment"]
    clean, rot3, trans = w[("ours", "none")], w[("ours", "rot3")], w[("ours", "trans100")]
    s = {"lidar_only": "aa" * 32, "camera_only": "bb" * 32}
    again = ablation_sweep(tmp_path / "ref", "ours", {}, {"none": clean + 3, "rot3": rot3 - 7,
                                                          "trans100": trans + 3}, seeds=(0,), streams=s)
    three = ablation_sweep(tmp_path / "e3", "ours_aug", {"augment": {**AUG, "epochs": 3}},
                           {"none": clean + 3, "rot3": rot3 - 2, "trans100": trans + 3}, seeds=(0,), streams=s)
    lr = ablation_sweep(tmp_path / "lr", "ours_aug", {"augment": {**AUG, "lr": 1e-4}},
                        {"none": clean, "rot3": rot3 + 1, "trans100": trans}, seeds=(0,))
    text = "\n".join(ablation_section(ABLATIONS["augmentation"],
                                      judge.load_grid("ablation augmentation", [again, three, lr]), [ref]))
    row = next(x for x in text.splitlines() if x.startswith("| ours | "))
    assert "(n=4)" in row, row  # seeds 0-2 of the grid and seed 0 on S
    lines = {line.split(":")[0]: line for line in text.splitlines() if line.startswith("- ")}
    for variant, gain in (("ours + aug (augment.epochs=3)", "+5.00"), ("ours + aug (augment.lr=0.0001)", "+1.00")):
        line = lines[f"- {variant} vs ours, rot3"]
        assert f"rot3: mAP {gain} (paired, one seed" in line, line
        assert "mAP +0.00 (paired, one seed" in lines[f"- {variant} vs ours, trans100"]


def test_precision_check_asks_every_cell_to_stay_within_the_seed_noise(tmp_path):
    """fp32 from the grids (seed std 0.5 points everywhere); bf16 within 0.2 of it, but at
    conv_se's layers4 2 points above: that cell differs, the others are equal."""
    w = good_world()
    refs = [judge.load_grid(kind, [make_sweep(tmp_path / f"{kind}{s}", kind, w[kind], s, off)
                                   for s, off in enumerate(SEED_OFFSETS)])
            for kind in ("misalignment", "robustness")]
    bf16 = {"trainer": {"precision": "bf16-mixed"}}
    sweeps = []
    for fusion in ("lidar_only", "conv_se"):
        kind = "robustness"
        maps = {c: w[kind][(fusion, c)] + 0.2 for c in ("none", "layers4")}
        maps["rot3"] = w["misalignment"].get((fusion, "rot3"), maps["none"]) + 0.2
        if fusion == "conv_se":
            maps["layers4"] += 1.8
        sweeps.append(ablation_sweep(tmp_path / f"bf16_{fusion}", fusion, bf16, maps))
    text = "\n".join(ablation_section(ABLATIONS["precision"],
                                      judge.load_grid("ablation precision", sweeps), refs))
    lines = {line.split(":")[0]: line for line in text.splitlines() if line.startswith("- ")}
    assert lines["- conv_se (trainer.precision=bf16-mixed) vs conv_se, none"].endswith(
        "seed noise 0.50: **equal within the seed noise**")
    assert lines["- conv_se (trainer.precision=bf16-mixed) vs conv_se, layers4"].endswith(
        "**differs by more than the seed noise**")
    assert "- lidar_only (trainer.precision=bf16-mixed) vs lidar_only, rot3" not in lines  # no fp32 rot3 cell
    answer = next(line for line in text.splitlines() if line.startswith("**Answer**"))
    assert "not equal: conv_se (trainer.precision=bf16-mixed) at layers4" in answer
    assert "drop %" not in text  # an equality check shows mAP only


def test_variants_pooled_from_their_own_sweeps_are_methods_not_duplicate_seeds(tmp_path):
    """bf16 and fp32 of one seed, each its own sweep, plus a reference sweep with a cell the
    ablation does not ask for (trans100): no duplicate, nothing missing, two methods."""
    maps = {"none": 60.0, "rot3": 55.0, "layers4": 40.0}
    bf16 = ablation_sweep(tmp_path / "bf16", "conv_se", {"trainer": {"precision": "bf16-mixed"}}, maps)
    fp32 = ablation_sweep(tmp_path / "fp32", "conv_se", {"trainer": {"precision": "32-true"}},
                          {**maps, "trans100": 50.0})
    grid = load_ablations({"precision": [bf16, fp32]})["precision"]
    assert not [i for i in grid.table.issues if i.startswith(("duplicate", "missing"))], grid.table.issues
    assert sorted(grid.table.label(m) for m in grid.table.methods) == [
        "conv_se", "conv_se [trainer.precision=bf16-mixed]"]
    assert set(grid.table.corruptions) == set(maps)  # not the reference sweep's trans100
    assert [sw.count("ok") for sw in grid.sweeps] == [9, 12]  # the sweeps' own counts stay whole


def test_document_has_each_ablation_section_and_the_cli_takes_them(tmp_path):
    mis = reference_sweeps(tmp_path)
    clean = good_world()["misalignment"][("ours", "none")]
    three = ablation_sweep(tmp_path / "e3", "ours_aug", {"augment": {**AUG, "epochs": 3}},
                           {"none": clean, "rot3": clean, "trans100": clean}, seeds=(0,),
                           streams={"lidar_only": "aa" * 32, "camera_only": "bb" * 32})
    out = tmp_path / "docs" / "results.md"
    assert analysis_main(["results", "--misalignment", *map(str, mis), "--ablation", "augmentation",
                          str(three), "--out", str(out), "--bootstrap", "0"]) == 0
    text = out.read_text()
    assert "## Ablation: the last-epoch augmentation" in text and "--ablation augmentation" in text
    assert "## Ablation: the frozen camera" in text and "No sweep of this ablation was given" in text
    # the stream sets under seed 0's fusion models: the ablation's, and the grid's unnamed ones
    provenance = (out.parent / "provenance.md").read_text()
    seed0 = next(line for line in provenance.splitlines() if line.startswith("- seed 0: "))
    assert seed0.startswith("- seed 0: `camera_only=bbbbbbbbbbbb lidar_only=aaaaaaaaaaaa` (ours); not named (")
    assert "- seed 1: " not in provenance  # no record at seed 1 names its streams
    assert analysis_main(["results", "--misalignment", str(mis[0]), "--ablation", "nonesuch", str(three),
                          "--out", str(out)]) == 2


def add_bands(root: Path, seed: int, far_loss: float = 5.0) -> None:
    """by_range in every record under ``root``: rot3 loses 1, 2 and ``far_loss`` points from the
    near band to the far one (plus 0.3 per seed)."""
    for job in root.iterdir():
        if not (job / "metrics.json").is_file():
            continue
        doc = json.loads((job / "metrics.json").read_text())
        rot3 = doc["choices"]["corruption"] == "rot3"
        doc["metrics"]["by_range"] = {
            band: {"mAP": (50 - (loss + 0.3 * seed if rot3 else 0.0)) / 100.0}
            for band, loss in (("0-10m", 1), ("10-20m", 2), ("20m+", far_loss))}
        (job / "metrics.json").write_text(json.dumps(doc))


def test_range_check_pairs_the_bands_by_seed(tmp_path):
    """rot3 costs the far band 4 points more than the near one at every seed: it grows with range."""
    from fusionlab.analysis.paper import range_section

    roots = reference_sweeps(tmp_path)
    for seed, root in enumerate(roots):
        add_bands(root, seed)
    text = "\n".join(range_section(judge.load_grid("misalignment", roots)))
    line = next(x for x in text.splitlines() if x.startswith("- conv_se, rot3"))
    assert "paired over 3 seeds" in line and line.endswith("**grows with range**")
    assert next(x for x in text.splitlines() if x.startswith("- conv_se, trans100")).endswith("**undecided**")


def test_range_check_pools_the_reference_rows_the_ablations_ran(tmp_path):
    """The grid has seed 0; an ablation ran plain conv_se at seeds 1 and 2 beside its unfrozen
    variant. The plain rows join the range check (3 seeds), the variant's do not."""
    from fusionlab.analysis.paper import range_section

    grid = reference_sweeps(tmp_path)[0]
    add_bands(grid, 0)
    maps = {"none": 60.0, "rot3": 55.0, "trans100": 50.0}
    plain = ablation_sweep(tmp_path / "plain", "conv_se", {}, maps, seeds=(1, 2))
    add_bands(plain, 1)
    unfrozen = ablation_sweep(tmp_path / "uf", "conv_se", {"schedule": {"freeze_camera": False}}, maps,
                              seeds=(1, 2))
    add_bands(unfrozen, 1, far_loss=1.0)  # pooled, it would make the far band lose nothing more
    ablation = load_ablations({"frozen_camera": [unfrozen, plain]})["frozen_camera"]
    text = "\n".join(range_section(judge.load_grid("misalignment", [grid]), [ablation]))
    row = next(x for x in text.splitlines() if x.startswith("| conv_se | 20m+ |"))
    assert "(n=3)" in row, row
    line = next(x for x in text.splitlines() if x.startswith("- conv_se, rot3"))
    assert "paired over 3 seeds" in line and line.endswith("**grows with range**"), line
