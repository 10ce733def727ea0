"""Every config group composes; seeds and bad names behave as documented."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException

from fusionlab.cli import CONFIG_DIR

GROUPS = ["data", "backbone", "fusion", "corruption", "augment", "schedule", "trainer", "experiment",
          "paths", "method", "scale"]
REQUIRED = {
    "fusion": {"add", "concat", "fc", "conv", "conv_encdec", "conv_se", "ours", "lidar_only", "camera_only"},
    "corruption": {"none", "trans10", "trans100", "rot1", "rot3", "trans10_rot1", "layers16", "layers4",
                   "layers1", "points90", "points80", "points50"},
    "augment": {"none", "last_epoch_noise"},
    "experiment": {"smoke", "misalignment_grid", "robustness_grid"},
    "backbone": {"small", "paper", "tiny"},
}


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (Path(CONFIG_DIR) / group).glob("*.yaml"))


@pytest.mark.parametrize("group", sorted(REQUIRED))
def test_required_names_exist(group):
    assert REQUIRED[group] <= set(options(group))


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in options(g)
                                          if not (g == "data" and o in ("nuscenes", "kitti"))])
def test_every_option_composes(compose_cfg, group, option):
    cfg = compose_cfg(f"{group}={option}")
    assert cfg.fusion.name and cfg.corruption.name and cfg.data.name


def test_seed_zero_is_honoured(compose_cfg):
    from fusionlab.experiment import choices_of

    assert choices_of(compose_cfg("seed=0"))["seed"] == 0


def test_method_sets_fusion_and_augment(compose_cfg):
    cfg = compose_cfg("method=ours_aug")
    assert cfg.fusion.name == "ours" and cfg.augment.name == "last_epoch_noise"


def test_a_plain_step_needs_no_method_file(compose_cfg):
    """conf/method holds only combined rows; ``method=<step>`` is that step without augmentation."""
    assert options("method") == ["ours_aug"]
    for step in options("fusion"):
        cfg = compose_cfg(f"method={step}")
        assert cfg.fusion.name == step and cfg.augment.name == "none"


def test_smoke_shrinks_sizes(compose_cfg):
    cfg = compose_cfg("experiment=smoke")
    assert cfg.data.max_samples.train <= 16 and cfg.backbone.name == "tiny"


def test_wrong_group_option_is_a_hydra_error(compose_cfg):
    with pytest.raises(ConfigCompositionException, match="fusion"):
        compose_cfg("fusion=nonexistent")


def test_wrong_key_is_a_hydra_error(compose_cfg):
    with pytest.raises(ConfigCompositionException, match="no_such_key"):
        compose_cfg("schedule.no_such_key=1")
