"""The fusion steps of the study (docs/recipe.md §2), one small class each, depending on torch only.

Every step is built from the two input widths, ``cam_channels`` (Cc) and ``lidar_channels`` (Cl),
exposes ``out_channels`` and is called as ``step(cam_bev, lidar_bev)``, camera first. Every
concatenation is ``[camera, lidar]`` along channels. At Cc=256, Cl=384 the layers (and parameter
counts) are exactly those of the authors' code (ViktorKare/bevf). Another codebase can import this
module alone and use a step as a drop-in layer. A config names its step's class with ``_target_``
(this module's or the user's own; ``fusionlab.model.step_class`` imports it). ``FUSION_STEPS``
maps the built-in names to classes for callers that pass a bare name (tests, old checkpoints).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

BN_EPS = 1e-3
BN_MOMENTUM = 0.01


def cbr(cin: int, cout: int, k: int = 3, stride: int = 1, bias: bool = False) -> nn.Sequential:
    """Conv2d(k, padding k//2) + BatchNorm2d(eps 1e-3, momentum 0.01) + ReLU, as mmcv ConvModule."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=bias),
        nn.BatchNorm2d(cout, eps=BN_EPS, momentum=BN_MOMENTUM),
        nn.ReLU(inplace=True),
    )


def deconv_bn_relu(cin: int, cout: int, stride: int) -> nn.Sequential:
    """ConvTranspose2d(kernel = stride = s, no bias) + BN + ReLU: a SECOND-FPN up-sampling block."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, stride, stride=stride, bias=False),
        nn.BatchNorm2d(cout, eps=BN_EPS, momentum=BN_MOMENTUM),
        nn.ReLU(inplace=True),
    )


def second_stage(cin: int, cout: int, stride: int, extra: int) -> nn.Sequential:
    """A SECOND stage: one strided 3x3 CBR (cin -> cout) then ``extra`` 3x3 CBRs at cout."""
    return nn.Sequential(cbr(cin, cout, 3, stride), *[cbr(cout, cout, 3) for _ in range(extra)])


def init_weights(module: nn.Module) -> None:
    """Kaiming-normal (fan_out, relu) for (transposed) convs, zero bias; BN weight 1, bias 0."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm1d | nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def match_size(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Crop an up-sampled map to ``ref``'s H x W (odd sizes round up on the way down)."""
    return x[..., : ref.shape[-2], : ref.shape[-1]]


class SE(nn.Module):
    """Liang's squeeze-excitation: global average pool, ONE 1x1 conv c->c + bias, sigmoid, x * gate.

    No channel reduction and no FC-ReLU-FC pair: this is the variant in the BEVFusion-Liang code.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.gate = nn.Sequential(
            nn.AdaptiveAvgPool2d(1), nn.Conv2d(channels, channels, 1, bias=True), nn.Sigmoid()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gate(x)


class FusionStep(nn.Module):
    """Base class: holds the widths, checks the inputs, resizes the camera map to the LiDAR map."""

    name: str = ""
    needs_camera: bool = True
    needs_lidar: bool = True

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__()
        if cam_channels <= 0 or lidar_channels <= 0:
            raise ValueError(
                f"fusion {self.name!r}: channel widths must be positive, got cam_channels="
                f"{cam_channels}, lidar_channels={lidar_channels}"
            )
        self.cam_channels = int(cam_channels)
        self.lidar_channels = int(lidar_channels)
        self.out_channels = 0

    def _inputs(
        self, cam: torch.Tensor | None, lid: torch.Tensor | None
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        if self.needs_camera and cam is None:
            raise ValueError(f"fusion {self.name!r} needs a camera BEV map, got None")
        if self.needs_lidar and lid is None:
            raise ValueError(f"fusion {self.name!r} needs a LiDAR BEV map, got None")
        for t, c, what in ((cam, self.cam_channels, "camera"), (lid, self.lidar_channels, "LiDAR")):
            if t is not None and self._uses(what) and t.shape[1] != c:
                raise ValueError(
                    f"fusion {self.name!r}: {what} BEV has {t.shape[1]} channels, expected {c}"
                )
        if cam is not None and lid is not None and cam.shape[-2:] != lid.shape[-2:]:
            # Both maps cover the same extent, so resize with align_corners=False (cell centres).
            cam = F.interpolate(cam, size=lid.shape[-2:], mode="bilinear", align_corners=False)
        return cam, lid

    def _uses(self, what: str) -> bool:
        return self.needs_camera if what == "camera" else self.needs_lidar

    @staticmethod
    def _cat(cam: torch.Tensor, lid: torch.Tensor) -> torch.Tensor:
        return torch.cat([cam, lid], dim=1)


class Add(FusionStep):
    """Element-wise add (MVXNet): ``CBR(Cc->Cl, 3)(cam) + lid``, nothing after the sum. Out Cl."""

    name = "add"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        self.cam_proj = cbr(cam_channels, lidar_channels, 3)
        self.out_channels = lidar_channels
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        return self.cam_proj(cam) + lid


class Concat(FusionStep):
    """Concatenation (PointPainting row): ``[cam, lid]`` on channels, no parameters. Out Cc+Cl."""

    name = "concat"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        self.out_channels = cam_channels + lidar_channels

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        return self._cat(cam, lid)


class FC(FusionStep):
    """Fully connected (PointFusion row): per-cell FC, 1x1 Conv2d(Cc+Cl -> Cl, bias) + BN + ReLU."""

    name = "fc"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        self.fc = cbr(cam_channels + lidar_channels, lidar_channels, 1, bias=True)
        self.out_channels = lidar_channels
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        return self.fc(self._cat(cam, lid))


class Conv(FusionStep):
    """Convolution: ``CBR(Cc+Cl -> Cl, 3)`` on ``[cam, lid]``. Out Cl."""

    name = "conv"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        self.reduce = cbr(cam_channels + lidar_channels, lidar_channels, 3)
        self.out_channels = lidar_channels
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        return self.reduce(self._cat(cam, lid))


class ConvSE(Conv):
    """Convolution + SE (BEVFusion-Liang, the baseline): ``SE(Cl)(CBR(Cc+Cl -> Cl, 3)(cat))``."""

    name = "conv_se"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        self.se = SE(lidar_channels)
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        return self.se(super().forward(cam_bev, lidar_bev))


def _split(lidar_channels: int, parts: int, step: str) -> int:
    if lidar_channels % parts:
        raise ValueError(
            f"fusion {step!r} derives widths Cl/{parts}: lidar_channels={lidar_channels} must be a "
            f"multiple of {parts}"
        )
    return lidar_channels // parts


class ConvEncDec(FusionStep):
    """Convolution + encoder-decoder, BEVFusion-MIT style (ConvFuser + SECOND/SECOND-FPN decoder).

    ``CBR(Cc+Cl -> 2/3 Cl, 3)``; encoder stage 0 at full resolution (3x3 to Cl/3, then 5 more 3x3),
    stage 1 on stage 0's output at stride 2 (3x3 to 2/3 Cl, then 5 more); decoder: per stage a
    ConvTranspose(k = s, stride s) + BN + ReLU to 2/3 Cl (s = 1, 2); the two are concatenated.
    No SE. Out 4/3 Cl (512 at paper size).
    """

    name = "conv_encdec"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        third = _split(lidar_channels, 3, self.name)
        self.reduce = cbr(cam_channels + lidar_channels, 2 * third, 3)
        self.stage0 = second_stage(2 * third, third, 1, 5)
        self.stage1 = second_stage(third, 2 * third, 2, 5)
        self.up0 = deconv_bn_relu(third, 2 * third, 1)
        self.up1 = deconv_bn_relu(2 * third, 2 * third, 2)
        self.out_channels = 4 * third
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        x = self.reduce(self._cat(cam, lid))
        x0 = self.stage0(x)
        x1 = self.stage1(x0)
        return torch.cat([self.up0(x0), match_size(self.up1(x1), x0)], dim=1)


class Ours(FusionStep):
    """The proposed step: convolution + three-level encoder-decoder + SE, as in the authors' code.

    Honest description (the paper's "three parallel branches" wording is looser than the code):
    ``CBR(Cc+Cl -> Cl, 3)`` on ``[cam, lid]``, then a SECOND-style FPN CHAIN, each stage fed by
    the previous one: x0 = two 3x3 CBRs at full resolution, Cl channels (the "pass-through" branch
    still has two convs); x1 = from x0, a stride-2 3x3 to 2/3 Cl + one 3x3 (half resolution);
    x2 = from x1, a stride-2 3x3 to Cl/6 + five 3x3 (quarter resolution). Decoder, ConvTranspose
    (k = s, stride s) + BN + ReLU: x0 1x1 to Cl, x1 k2s2 to 2/3 Cl, x2 k4s4 to Cl/3. The three
    are CONCATENATED (not summed), then Liang's SE acts on the concatenation. Out 2 Cl (768).
    """

    name = "ours"

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, lidar_channels)
        sixth = _split(lidar_channels, 6, self.name)
        cl = lidar_channels
        self.reduce = cbr(cam_channels + cl, cl, 3)
        self.stage0 = second_stage(cl, cl, 1, 1)
        self.stage1 = second_stage(cl, 4 * sixth, 2, 1)
        self.stage2 = second_stage(4 * sixth, sixth, 2, 5)
        self.up0 = deconv_bn_relu(cl, cl, 1)
        self.up1 = deconv_bn_relu(4 * sixth, 4 * sixth, 2)
        self.up2 = deconv_bn_relu(sixth, 2 * sixth, 4)
        self.out_channels = 2 * cl
        self.se = SE(self.out_channels)
        init_weights(self)

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor) -> torch.Tensor:
        cam, lid = self._inputs(cam_bev, lidar_bev)
        x = self.reduce(self._cat(cam, lid))
        x0 = self.stage0(x)
        x1 = self.stage1(x0)
        x2 = self.stage2(x1)
        y = torch.cat(
            [self.up0(x0), match_size(self.up1(x1), x0), match_size(self.up2(x2), x0)], dim=1
        )
        return self.se(y)


class LidarOnly(FusionStep):
    """LiDAR-only reference (PointPillars row): the LiDAR map alone; no camera stream is run."""

    name = "lidar_only"
    needs_camera = False

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(max(cam_channels, 1), lidar_channels)
        self.out_channels = lidar_channels

    def forward(self, cam_bev: torch.Tensor | None, lidar_bev: torch.Tensor) -> torch.Tensor:
        return self._inputs(None, lidar_bev)[1]


class CameraOnly(FusionStep):
    """Camera-only reference (FCOS3D/SMOKE row): the camera map alone; no LiDAR stream is run."""

    name = "camera_only"
    needs_lidar = False

    def __init__(self, cam_channels: int, lidar_channels: int):
        super().__init__(cam_channels, max(lidar_channels, 1))
        self.out_channels = cam_channels

    def forward(self, cam_bev: torch.Tensor, lidar_bev: torch.Tensor | None) -> torch.Tensor:
        return self._inputs(cam_bev, None)[0]


FUSION_STEPS: dict[str, type[FusionStep]] = {
    cls.name: cls
    for cls in (Add, Concat, FC, Conv, ConvEncDec, ConvSE, Ours, LidarOnly, CameraOnly)
}


def build_fusion(name: str, cam_channels: int, lidar_channels: int) -> FusionStep:
    """The built-in fusion step called ``name`` (a key of ``FUSION_STEPS``) for the given input widths."""
    if name not in FUSION_STEPS:
        raise ValueError(f"fusion.name={name!r} is not one of {sorted(FUSION_STEPS)}")
    return FUSION_STEPS[name](cam_channels, lidar_channels)
