"""The detector and its parts; ``build_detector`` composes one from the config nodes.

``backbone_cfg`` is a node of ``conf/backbone/<size>.yaml`` (sections ``lidar``, ``camera``,
``head``, ``point_velocity``, plus ``bev_cell``, ``image_size``, ``channels_last``); the fusion step is a
``conf/fusion/<name>.yaml`` node (its class in ``_target_``) or a built-in name of ``FUSION_STEPS``.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping, Sequence

import torch

from ..grid import BEVGrid
from .camera import CameraStream
from .detector import Detector
from .fusion import FUSION_STEPS, FusionStep, build_fusion
from .head import CenterHead
from .lidar import LidarStream
from .point_velocity import PointVelocity

__all__ = [
    "FUSION_STEPS",
    "CameraStream",
    "CenterHead",
    "Detector",
    "FusionStep",
    "LidarStream",
    "build_detector",
    "build_fusion",
    "step_class",
]

REPORT_KEYS = ("label", "description", "order")
"""Keys of a fusion node that only the reports read (the model ignores them)."""


def step_class(fusion: str | Mapping) -> type[FusionStep]:
    """The class of a fusion step: a config node's ``_target_`` (dotted path), else a built-in name.

    A path that does not import, or names something that is not a ``FusionStep``, raises one line
    naming ``fusion._target_``.
    """
    node = {"name": fusion} if isinstance(fusion, str) else fusion
    target = node.get("_target_")
    if target is None:
        name = node.get("name")
        if name not in FUSION_STEPS:
            raise ValueError(f"fusion.name={name!r} is not one of {sorted(FUSION_STEPS)}")
        return FUSION_STEPS[name]
    module, _, attr = str(target).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"fusion._target_={target!r} cannot be imported: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, FusionStep)):
        raise ValueError(f"fusion._target_={target!r} is not a subclass of fusionlab.model.fusion.FusionStep")
    return cls


def _plain(node):
    """DictConfig/ListConfig (or plain containers) -> dicts, lists and scalars."""
    if isinstance(node, Mapping) or hasattr(node, "items"):
        return {str(k): _plain(v) for k, v in node.items()}
    if isinstance(node, Sequence) and not isinstance(node, str | bytes):
        return [_plain(v) for v in node]
    return node


def _kwargs(cls, section: Mapping | None, where: str, fixed: Sequence[str]) -> dict:
    """Config section -> constructor kwargs; an unknown key raises naming ``where.key``."""
    section = dict(section or {})
    known = set(inspect.signature(cls.__init__).parameters) - {"self", *fixed}
    unknown = sorted(set(section) - known)
    if unknown:
        raise ValueError(
            f"unknown key(s) {[f'{where}.{k}' for k in unknown]}; known: {sorted(known)}"
        )
    return section


def build_detector(
    backbone_cfg: Mapping,
    fusion: str | Mapping,
    grid: BEVGrid,
    classes: Sequence[str],
) -> Detector:
    """The detector for a model size, a fusion step, the shared BEV grid and the class list.

    ``lidar_only`` gets no camera stream and ``camera_only`` no LiDAR stream. With
    ``backbone.channels_last`` the whole model uses channels-last memory (faster convs on CPU).
    """
    cfg = _plain(backbone_cfg)
    fcfg = {"name": fusion} if isinstance(fusion, str) else _plain(fusion)
    step = step_class(fcfg)
    name = fcfg.pop("name", None)
    for key in ("_target_", *REPORT_KEYS):
        fcfg.pop(key, None)
    if fcfg:
        raise ValueError(f"unknown key(s) {[f'fusion.{k}' for k in fcfg]} for fusion {name!r}")
    cell = cfg.get("bev_cell")
    if cell is not None and abs(float(cell) - grid.cell) > 1e-9:
        raise ValueError(
            f"backbone.bev_cell={cell} but the BEV grid was built with cell {grid.cell}"
        )
    cl = bool(cfg.get("channels_last", False))

    lidar = camera = None
    lidar_ch = cam_ch = 0
    if step.needs_lidar:
        kw = _kwargs(LidarStream, cfg.get("lidar"), "backbone.lidar", ("grid", "channels_last"))
        lidar = LidarStream(grid, channels_last=cl, **kw)
        lidar_ch = lidar.out_channels
    if step.needs_camera:
        kw = _kwargs(CameraStream, cfg.get("camera"), "backbone.camera", ("grid", "channels_last"))
        camera = CameraStream(grid, channels_last=cl, **kw)
        cam_ch = camera.out_channels
    fusion_step = step(cam_ch, lidar_ch)
    if name and fusion_step.name != name:  # the config's name is the step's identity (cache, checkpoints)
        fusion_step.name = name
    kw = _kwargs(CenterHead, cfg.get("head"), "backbone.head", ("in_channels", "grid", "classes"))
    head = CenterHead(fusion_step.out_channels, grid, list(classes), **kw)
    point_velocity = None
    if lidar is not None and cfg.get("point_velocity") is not None:  # camera_only keeps the head's
        kw = _kwargs(PointVelocity, cfg["point_velocity"], "backbone.point_velocity", ())
        point_velocity = PointVelocity(**kw)
    model = Detector(lidar, camera, fusion_step, head, point_velocity)
    if cl:
        model = model.to(memory_format=torch.channels_last)
    return model
