"""Fusion steps: the paper's exact layers (parameter counts), widths, shapes, torch-only import."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
import torch
import yaml

from fusionlab.grid import BEVGrid
from fusionlab.model import build_detector, step_class
from fusionlab.model import fusion as fusion_mod
from fusionlab.model.fusion import FUSION_STEPS, SE, build_fusion

ROOT = Path(__file__).resolve().parents[1]
CC, CL = 256, 384  # paper widths

# docs/recipe.md §2.10: conv weights + BN affine + biases, no buffers.
PAPER_PARAMS = {
    "add": 885_504,
    "concat": 0,
    "fc": 246_912,
    "conv": 2_212_608,
    "conv_se": 2_360_448,
    "conv_encdec": 6_051_840,
    "ours": 7_809_280,
    "lidar_only": 0,
    "camera_only": 0,
}
PAPER_OUT = {
    "add": 384,
    "concat": 640,
    "fc": 384,
    "conv": 384,
    "conv_se": 384,
    "conv_encdec": 512,
    "ours": 768,
    "lidar_only": 384,
    "camera_only": 256,
}


def backbone(name: str) -> dict:
    return yaml.safe_load((ROOT / "conf" / "backbone" / f"{name}.yaml").read_text())


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_each_config_file_names_its_class_and_labels():
    """conf/fusion/<name>.yaml alone defines a step: its class by ``_target_``, and its labels."""
    files = {
        p.stem: yaml.safe_load(p.read_text()) for p in (ROOT / "conf" / "fusion").glob("*.yaml")
    }
    assert set(files) == set(PAPER_PARAMS)
    for stem, cfg in files.items():
        assert cfg["name"] == stem
        assert step_class(cfg) is FUSION_STEPS[stem] and FUSION_STEPS[stem].name == stem
        assert cfg["label"] and cfg["description"] and isinstance(cfg["order"], int)


def test_a_bad_target_is_one_line_naming_the_key():
    for target in ("no_such_module.Step", "fusionlab.model.fusion.Nope", "fusionlab.model.fusion.SE"):
        with pytest.raises(ValueError, match=r"^fusion\._target_=") as info:
            step_class({"_target_": target, "name": "x"})
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", sorted(PAPER_PARAMS))
def test_paper_parameter_counts_and_widths(name):
    step = FUSION_STEPS[name](CC, CL)
    assert n_params(step) == PAPER_PARAMS[name]
    assert step.out_channels == PAPER_OUT[name]


def test_paper_counts_come_from_the_paper_config():
    """backbone=paper gives Cl=384, Cc=256, so the built fusion steps carry the paper's layers."""
    grid = BEVGrid(-50, -50, 50, 50, -5, 3, 0.5)
    with torch.device("meta"):  # shapes only: no memory, no compute
        for name in ("conv_se", "ours"):
            det = build_detector(backbone("paper"), name, grid, ["car"] * 10)
            assert det.lidar.out_channels == CL and det.camera.out_channels == CC
            assert n_params(det.fusion) == PAPER_PARAMS[name]
            assert det.head.in_channels == PAPER_OUT[name]


@pytest.mark.parametrize("name", sorted(PAPER_PARAMS))
def test_shapes_at_paper_size(name):
    with torch.device("meta"):
        step = FUSION_STEPS[name](CC, CL)
        out = step(torch.empty(2, CC, 200, 200), torch.empty(2, CL, 200, 200))
    assert tuple(out.shape) == (2, PAPER_OUT[name], 200, 200)


@pytest.mark.parametrize("name", sorted(PAPER_PARAMS))
def test_shapes_at_small_size(name):
    cfg = backbone("small")
    cl = sum(cfg["lidar"]["fpn_channels"])
    cc = cfg["camera"]["bev_channels"][-1]
    # half the paper's LiDAR width, a quarter of its camera's: at a quarter of both (96, the
    # paper's ratio) the LiDAR stream underfitted (conf/backbone/small.yaml)
    assert (cl, cc) == (CL // 2, CC // 4)
    step = FUSION_STEPS[name](cc, cl).eval()
    torch.manual_seed(0)
    cam, lid = torch.randn(1, cc, 64, 64), torch.randn(1, cl, 64, 64)
    with torch.no_grad():
        out = step(cam, lid)
    assert tuple(out.shape) == (1, step.out_channels, 64, 64)
    expected = {"camera_only": cc, "concat": cc + cl}.get(name, PAPER_OUT[name] * cl // CL)
    assert step.out_channels == expected
    assert torch.isfinite(out).all()
    if name == "lidar_only":
        assert torch.equal(out, lid)
    if name == "camera_only":
        assert torch.equal(out, cam)
    if name == "concat":
        assert torch.equal(out[:, :cc], cam) and torch.equal(out[:, cc:], lid)  # camera first


def test_odd_grid_sizes_keep_full_resolution():
    with torch.no_grad():
        for name in ("conv_encdec", "ours"):
            step = FUSION_STEPS[name](16, 24).eval()
            out = step(torch.randn(1, 16, 13, 11), torch.randn(1, 24, 13, 11))
            assert tuple(out.shape[-2:]) == (13, 11)


def test_camera_map_is_resized_to_the_lidar_map():
    step = FUSION_STEPS["concat"](4, 6)
    cam = torch.ones(1, 4, 8, 8)
    out = step(cam, torch.zeros(1, 6, 16, 16))
    assert tuple(out.shape) == (1, 10, 16, 16)
    assert torch.allclose(out[:, :4], torch.ones(1, 4, 16, 16))


def test_each_step_reads_both_inputs():
    """A fusion step that ignored one sensor would silently turn into a single-sensor model."""
    torch.manual_seed(0)
    for name, cls in FUSION_STEPS.items():
        step = cls(8, 12).eval()
        cam, lid = torch.randn(1, 8, 8, 8), torch.randn(1, 12, 8, 8)
        with torch.no_grad():
            base = step(cam, lid)
            dcam = not torch.allclose(step(cam + 1, lid), base)
            dlid = not torch.allclose(step(cam, lid + 1), base)
        assert (dcam, dlid) == (cls.needs_camera, cls.needs_lidar), name


def test_se_is_liangs_single_conv_gate():
    se = SE(6)
    convs = [m for m in se.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 1 and convs[0].bias is not None and convs[0].weight.shape == (6, 6, 1, 1)
    x = torch.randn(2, 6, 5, 5)
    gate = torch.sigmoid(convs[0](x.mean((2, 3), keepdim=True)))
    assert torch.allclose(se(x), x * gate, atol=1e-6)


def test_initialisation():
    torch.manual_seed(0)
    step = FUSION_STEPS["conv_se"](CC, CL)
    conv = step.reduce[0]
    fan_out = conv.out_channels * conv.kernel_size[0] * conv.kernel_size[1]
    assert conv.weight.std().item() == pytest.approx(math.sqrt(2 / fan_out), rel=0.02)
    bn = step.reduce[1]
    assert torch.all(bn.weight == 1) and torch.all(bn.bias == 0)
    assert bn.eps == 1e-3 and bn.momentum == 0.01


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="multiple of 6"):
        FUSION_STEPS["ours"](16, 20)
    with pytest.raises(ValueError, match="needs a camera"):
        FUSION_STEPS["conv"](4, 6)(None, torch.zeros(1, 6, 4, 4))
    with pytest.raises(ValueError, match="LiDAR BEV has 5 channels"):
        FUSION_STEPS["conv"](4, 6)(torch.zeros(1, 4, 4, 4), torch.zeros(1, 5, 4, 4))
    with pytest.raises(ValueError, match="fusion.name='sum'"):
        build_fusion("sum", 4, 6)


def test_fusion_module_depends_on_torch_only():
    """Another codebase (an mmdet3d fork) must be able to import fusion.py on its own."""
    tree = ast.parse(Path(fusion_mod.__file__).read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in fusion.py"
            roots.add(node.module.split(".")[0])
    assert roots <= {"torch", "__future__"}
