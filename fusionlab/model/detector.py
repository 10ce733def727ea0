"""The detector: LiDAR stream, camera stream, fusion step and head, by constructor injection.

Reads a ``fusionlab.data.batch.Batch`` and nothing else (the model never reads files). Training
returns a dict of named losses with ``total``; ``predict`` returns boxes per sample, as
torchvision's detection models do.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

import torch
from torch import nn

from .camera import CameraStream
from .fusion import FusionStep
from .head import CenterHead
from .lidar import LidarStream
from .point_velocity import PointVelocity


class Detector(nn.Module):
    """``fusion(camera(images, lidar2img), lidar(points))`` -> ``head``.

    ``lidar`` is None for ``camera_only`` and ``camera`` is None for ``lidar_only``; a stream the
    fusion step does not read must not be passed (it would be trained for nothing).
    ``point_velocity`` (decoding only, nothing to train) reads the boxes' velocities from the
    sweeps; it needs the LiDAR stream, since a model without it must not read points.
    """

    def __init__(
        self,
        lidar: LidarStream | None,
        camera: CameraStream | None,
        fusion: FusionStep,
        head: CenterHead,
        point_velocity: PointVelocity | None = None,
    ):
        super().__init__()
        name = fusion.name
        for stream, needed, what in (
            (lidar, fusion.needs_lidar, "LiDAR"),
            (camera, fusion.needs_camera, "camera"),
        ):
            if needed and stream is None:
                raise ValueError(f"fusion {name!r} needs a {what} stream, got None")
            if not needed and stream is not None:
                raise ValueError(f"fusion {name!r} reads no {what} stream; pass None for it")
        if lidar is not None and lidar.out_channels != fusion.lidar_channels:
            raise ValueError(
                f"LiDAR stream gives {lidar.out_channels} channels, fusion {name!r} expects "
                f"{fusion.lidar_channels}"
            )
        if camera is not None and camera.out_channels != fusion.cam_channels:
            raise ValueError(
                f"camera stream gives {camera.out_channels} channels, fusion {name!r} expects "
                f"{fusion.cam_channels}"
            )
        if head.in_channels != fusion.out_channels:
            raise ValueError(
                f"head takes {head.in_channels} channels, fusion {name!r} gives "
                f"{fusion.out_channels}"
            )
        self.lidar = lidar
        self.camera = camera
        self.fusion = fusion
        self.head = head
        if point_velocity is not None and lidar is None:
            raise ValueError(
                f"fusion {name!r} reads no LiDAR, so backbone.point_velocity cannot read the sweeps; "
                "set it to null"
            )
        self.point_velocity = point_velocity
        self.camera_frozen = False

    # ---------------------------------------------------------------- features
    def bev_features(self, batch, with_depth: bool = False) -> dict[str, torch.Tensor]:
        """BEV maps (B, C, H, W): ``camera`` and ``lidar`` (those that run) and ``fused``; with
        ``with_depth`` also ``depth``, the camera's depth net output (``CameraStream.depth_loss``).

        A frozen camera stream runs under no_grad: nothing flows back into it anyway.
        """
        out: dict[str, torch.Tensor] = {}
        if self.camera is not None:
            with torch.set_grad_enabled(torch.is_grad_enabled() and not self.camera_frozen):
                if with_depth:
                    out["camera"], out["depth"] = self.camera(
                        batch.images, batch.lidar2img, with_depth=True)
                else:  # the stream's plain call, which the shared evaluation's wrapper takes
                    out["camera"] = self.camera(batch.images, batch.lidar2img)
        if self.lidar is not None:
            out["lidar"] = self.lidar(batch.points, batch.size)
        out["fused"] = self.fusion(out.get("camera"), out.get("lidar"))
        return out

    def forward(self, batch) -> dict[str, torch.Tensor]:
        """Named, weighted losses (heatmap, offset, z, size, yaw, velocity; moving with the gate;
        depth while a depth-supervised camera trains) and their ``total``."""
        camera = self.camera
        supervise = (camera is not None and camera.training
                     and getattr(camera, "depth_supervision", 0.0) > 0)
        feats = self.bev_features(batch, with_depth=supervise)
        losses = self.head.loss(feats["fused"], batch)
        if supervise:
            losses["depth"] = camera.depth_supervision * camera.depth_loss(
                feats["depth"], batch.points, batch.lidar2img, batch.images.shape[-2:])
        losses["total"] = torch.stack(list(losses.values())).sum()
        return losses

    @torch.no_grad()
    def predict(self, batch, **decode_kw) -> list[dict]:
        """Boxes per sample (numpy dicts, ``CenterHead.decode_maps``, their velocities from the
        sweeps with ``point_velocity``); call ``.eval()`` first."""
        preds = self.head.decode(self.bev_features(batch)["fused"], **decode_kw)
        if self.point_velocity is None:
            return preds
        points = batch.points.float().cpu()
        owner = points[:, 0].long()
        return [
            self.point_velocity.refine(points[owner == i, 1:], pred, self.head.classes)
            for i, pred in enumerate(preds)
        ]

    # ---------------------------------------------------------------- compilation
    def compile_parts(self, **compile_kw) -> list[str]:
        """``torch.compile`` the dense parts in place (``trainer.compile``); returns their names.

        Compiled: the LiDAR stream's SECOND backbone and FPN neck, the whole camera stream, the
        fusion step, the head's convolutions and its loss maps, in training and in evaluation
        (nn.Module.compile keeps the state_dict keys, so checkpoints are unchanged). Left eager,
        because their tensors' sizes depend on the data: the pillar feature net (the points
        kept in the grid, per-pillar maxima), the head's targets (the boxes kept) and decoding.
        """
        parts: list[tuple[str, nn.Module]] = []
        if self.lidar is not None:
            parts += [("lidar.backbone", self.lidar.backbone), ("lidar.neck", self.lidar.neck)]
        if self.camera is not None:
            parts.append(("camera", self.camera))
        parts += [("fusion", self.fusion), ("head", self.head)]
        for _, module in parts:
            module.compile(**compile_kw)
        # an instance attribute: the head's loss() and the class's other users find it first
        self.head.loss_maps = torch.compile(self.head.loss_maps, **compile_kw)
        return [name for name, _ in parts] + ["head.loss_maps"]

    # ---------------------------------------------------------------- staged training
    def freeze_camera(self) -> None:
        """No gradients into the camera stream; keep it in eval mode so BN statistics never move."""
        if self.camera is None:
            raise ValueError(f"fusion {self.fusion.name!r} has no camera stream to freeze")
        for p in self.camera.parameters():
            p.requires_grad_(False)
        self.camera_frozen = True
        self.camera.eval()

    def train(self, mode: bool = True) -> Detector:
        super().train(mode)
        if self.camera_frozen and self.camera is not None:
            self.camera.eval()
        return self

    def load_streams(
        self,
        lidar_only_state: Mapping[str, torch.Tensor] | None = None,
        camera_only_state: Mapping[str, torch.Tensor] | None = None,
    ) -> dict[str, list[str]]:
        """Copy pretrained streams from single-sensor detectors' ``state_dict()``s.

        From ``lidar_only_state``: the whole LiDAR stream (every tensor must fit, else ValueError)
        and each head tensor whose shape fits (a head for other fusion widths starts fresh where it
        does not, as mmcv's non-strict loading does). From ``camera_only_state``: the whole camera
        stream. Returns ``{"loaded": [keys], "skipped": ["key: why", ...]}``.
        """
        own = self.state_dict()
        new: dict[str, torch.Tensor] = {}
        report: dict[str, list[str]] = {"loaded": [], "skipped": []}
        plan = []
        if lidar_only_state is not None:
            if self.lidar is None:
                raise ValueError(f"fusion {self.fusion.name!r} has no LiDAR stream to load")
            plan.append((lidar_only_state, "lidar_only_state", "lidar.", True))
            plan.append((lidar_only_state, "lidar_only_state", "head.", False))
        if camera_only_state is not None:
            if self.camera is None:
                raise ValueError(f"fusion {self.fusion.name!r} has no camera stream to load")
            plan.append((camera_only_state, "camera_only_state", "camera.", True))
        for state, where, prefix, strict in plan:
            keys = [k for k in state if k.startswith(prefix)]
            if strict:
                want = sorted(k for k in own if k.startswith(prefix))
                if sorted(keys) != want:
                    missing = sorted(set(want) - set(keys))[:5]
                    extra = sorted(set(keys) - set(want))[:5]
                    raise ValueError(
                        f"{where} does not hold this model's {prefix[:-1]} stream "
                        f"(missing {missing}, "
                        f"unexpected {extra}); was it saved by a Detector of another size?"
                    )
            for k in keys:
                v = state[k]
                if k not in own:
                    report["skipped"].append(f"{k}: not in this model")
                elif tuple(v.shape) != tuple(own[k].shape):
                    if strict:
                        raise ValueError(
                            f"{where}[{k!r}] has shape {tuple(v.shape)}, this model needs "
                            f"{tuple(own[k].shape)} (another backbone size?)"
                        )
                    report["skipped"].append(
                        f"{k}: shape {tuple(v.shape)} != {tuple(own[k].shape)}"
                    )
                else:
                    new[k] = v
                    report["loaded"].append(k)
        self.load_state_dict(new, strict=False)
        return report

    # ---------------------------------------------------------------- checkpoints
    def signature(self) -> dict:
        """What a checkpoint must match to load into this model (primitive types only)."""
        g = self.head.grid
        shapes = ";".join(f"{k}:{tuple(v.shape)}" for k, v in sorted(self.state_dict().items()))
        return {
            "fusion": self.fusion.name,
            "lidar_channels": self.lidar.out_channels if self.lidar is not None else None,
            "camera_channels": self.camera.out_channels if self.camera is not None else None,
            "fused_channels": self.fusion.out_channels,
            "grid": [g.x_min, g.y_min, g.x_max, g.y_max, g.z_min, g.z_max, g.cell],
            "classes": list(self.head.classes),
            "layout": hashlib.sha1(shapes.encode()).hexdigest()[:16],
        }

    def check_compatible(self, saved: Mapping | None) -> None:
        """Raise ValueError naming every field where a checkpoint's signature differs from ours."""
        if not saved:
            raise ValueError("checkpoint carries no model signature; it was not saved by fusionlab")
        mine = self.signature()
        diffs = []
        for k, v in mine.items():
            s = saved.get(k, "<absent>")
            if isinstance(s, tuple):
                s = list(s)
            if s != v:
                diffs.append(f"{k}: checkpoint {s!r} vs model {v!r}")
        if diffs:
            order = (
                "fusion",
                "lidar_channels",
                "camera_channels",
                "fused_channels",
                "grid",
                "classes",
                "layout",
            )
            diffs.sort(key=lambda d: order.index(d.split(":")[0]))
            raise ValueError(
                "checkpoint does not fit this model (another fusion step, size, grid or class "
                "list): " + "; ".join(diffs)
            )
