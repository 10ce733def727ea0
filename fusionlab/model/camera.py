"""Camera stream: image CNN + neck (stride 8), Lift-Splat-Shoot view transform, BEV conv stack.

The view transform reads ``Batch.lidar2img`` (the REPORTED calibration, in the pixels of
``Batch.images``) and nothing else: camera-LiDAR misalignment enters the model here and only here.
Per pixel of the stride-8 feature map LSS predicts a depth distribution and a context vector; their
outer product is lifted along the pixel's ray with ``inverse(lidar2img)`` (per sample and camera,
since calibrations differ) and summed into BEV voxels with one ``index_add_`` over flat voxel
indices. The z bins are flattened into channels and a small conv stack gives the camera BEV.

With ``depth_supervision`` > 0 the depth distribution is also trained on the LiDAR, as BEVDepth
does: per feature cell, cross-entropy against the bin of the nearest keyframe return that
projects into it (docs/model.md, "Depth supervision").
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from ..grid import BEVGrid
from .fusion import cbr, init_weights

IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


class ImageBackbone(nn.Module):
    """A plain CNN: stage i = one stride-2 3x3 CBR to ``channels[i]`` + ``blocks[i]`` 3x3 CBRs.

    Stage i has stride 2^(i+1); the stages from stride 8 on are returned for the neck.
    (torchvision does not install beside the CPU torch here, so no ResNet/Swin.)
    """

    def __init__(self, channels: Sequence[int], blocks: Sequence[int]):
        super().__init__()
        if len(channels) != len(blocks) or len(channels) < 3:
            raise ValueError(
                f"backbone.camera.image_channels and image_blocks need equal lengths >= 3 "
                f"(stride 8 "
                f"is stage 3), got {list(channels)} and {list(blocks)}"
            )
        cins = [3, *channels[:-1]]
        self.stages = nn.ModuleList(
            nn.Sequential(cbr(ci, co, 3, 2), *[cbr(co, co, 3) for _ in range(n)])
            for ci, co, n in zip(cins, channels, blocks)
        )
        self.out_channels = list(channels[2:])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs = []
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i >= 2:
                outs.append(x)
        return outs


class ImageNeck(nn.Module):
    """FPN-lite to stride 8: 1x1 CBR laterals, deeper levels resized and summed, a 3x3 CBR."""

    def __init__(self, in_channels: Sequence[int], out_channels: int):
        super().__init__()
        self.laterals = nn.ModuleList(cbr(c, out_channels, 1) for c in in_channels)
        self.out = cbr(out_channels, out_channels, 3)
        self.out_channels = int(out_channels)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        x = self.laterals[0](feats[0])
        for lat, f in zip(self.laterals[1:], feats[1:]):
            x = x + F.interpolate(lat(f), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(x)


class LiftSplat(nn.Module):
    """Lift-Splat-Shoot: depth distribution x context per pixel, lifted and summed into BEV voxels.

    depth = (min, max, step) metres along the camera z axis, bins centred at min + (k + 0.5) step.
    Voxels: the BEV grid's cells in x/y and ``z_bins`` equal bins over the grid's z range.
    """

    def __init__(
        self,
        grid: BEVGrid,
        in_channels: int,
        depth: Sequence[float],
        z_bins: int,
        context_channels: int,
        bev_channels: Sequence[int],
        image_stride: int = 8,
    ):
        super().__init__()
        if len(depth) != 3 or not (0 < depth[0] < depth[1]) or depth[2] <= 0:
            raise ValueError(
                f"backbone.camera.depth must be [min > 0, max > min, step > 0], got {list(depth)}"
            )
        if z_bins < 1 or context_channels < 1 or not bev_channels:
            raise ValueError(
                f"backbone.camera: z_bins ({z_bins}), context_channels ({context_channels}) "
                f"must be "
                f">= 1 and bev_channels ({list(bev_channels)}) non-empty"
            )
        self.grid = grid
        self.d_min, self.d_max, self.d_step = (float(v) for v in depth)
        self.num_depth = round((self.d_max - self.d_min) / self.d_step)
        self.z_bins = int(z_bins)
        self.context_channels = int(context_channels)
        self.image_stride = int(image_stride)
        self.depth_net = nn.Conv2d(in_channels, self.num_depth + context_channels, 1)
        widths = [self.z_bins * context_channels, *bev_channels]
        self.bev = nn.Sequential(*[cbr(a, b, 3) for a, b in zip(widths[:-1], widths[1:])])
        self.out_channels = int(bev_channels[-1])
        self._frustums: dict[tuple, torch.Tensor] = {}

    def frustum(
        self, image_hw: tuple[int, int], feat_hw: tuple[int, int], device, dtype
    ) -> torch.Tensor:
        """(D * fh * fw, 4) homogeneous image points (u d, v d, d, 1); cached per size and device.

        u, v are the centres of the feature cells in the pixels of the input images.
        """
        key = (*image_hw, *feat_hw, str(device), dtype)
        f = self._frustums.get(key)
        if f is None:
            (ih, iw), (fh, fw) = image_hw, feat_hw
            d = self.d_min + (torch.arange(self.num_depth, dtype=torch.float64) + 0.5) * self.d_step
            v = (torch.arange(fh, dtype=torch.float64) + 0.5) * (ih / fh) - 0.5
            u = (torch.arange(fw, dtype=torch.float64) + 0.5) * (iw / fw) - 0.5
            dd, vv, uu = torch.meshgrid(d, v, u, indexing="ij")
            f = torch.stack([uu * dd, vv * dd, dd, torch.ones_like(dd)], -1).reshape(-1, 4)
            f = f.to(device=device, dtype=dtype)
            self._frustums[key] = f
        return f

    @torch.no_grad()
    def voxel_index(self, lidar2img: torch.Tensor, image_hw, feat_hw) -> torch.Tensor:
        """(B, C, D * fh * fw) flat index into (B, H, W, z) voxels; outside the grid -> B*H*W*z."""
        g = self.grid
        bsz, ncam = lidar2img.shape[:2]
        inv = torch.linalg.inv(lidar2img.double())[..., :3, :].to(torch.float32)  # (B, C, 3, 4)
        f = self.frustum(image_hw, feat_hw, lidar2img.device, torch.float32)
        pts = torch.einsum("bcij,nj->bcni", inv, f)  # (B, C, N, 3) LiDAR-frame points
        ix = torch.floor((pts[..., 0] - g.x_min) / g.cell).long()
        iy = torch.floor((pts[..., 1] - g.y_min) / g.cell).long()
        iz = torch.floor((pts[..., 2] - g.z_min) / ((g.z_max - g.z_min) / self.z_bins)).long()
        ok = (ix >= 0) & (ix < g.W) & (iy >= 0) & (iy < g.H) & (iz >= 0) & (iz < self.z_bins)
        b = torch.arange(bsz, device=lidar2img.device).view(bsz, 1, 1)
        idx = ((b * g.H + iy) * g.W + ix) * self.z_bins + iz
        dump = bsz * g.H * g.W * self.z_bins
        return torch.where(ok, idx, torch.full_like(idx, dump))

    def forward(self, feats: torch.Tensor, lidar2img: torch.Tensor, image_hw) -> torch.Tensor:
        """(B*C, Cin, fh, fw) image features + (B, C, 4, 4) lidar2img -> (B, Cc, H, W)."""
        return self.splat(self.depth_net(feats), lidar2img, image_hw)

    def splat(self, x: torch.Tensor, lidar2img: torch.Tensor, image_hw) -> torch.Tensor:
        """``forward`` from the depth net's output x (B*C, D + Cctx, fh, fw): the part that reads
        the calibration."""
        g = self.grid
        bsz, ncam = lidar2img.shape[:2]
        fh, fw = x.shape[-2:]
        depth = x[:, : self.num_depth].softmax(1)  # (BC, D, fh, fw)
        ctx = x[:, self.num_depth :]  # (BC, Cctx, fh, fw)
        # (BC, D, fh, fw, Cctx): frustum order d, v, u matches voxel_index.
        vol = depth.unsqueeze(-1) * ctx.permute(0, 2, 3, 1).unsqueeze(1)
        idx = self.voxel_index(lidar2img, tuple(image_hw), (fh, fw)).reshape(-1)
        cells = bsz * g.H * g.W * self.z_bins
        # Sum in fp32 even under autocast: many frustum points fall into one voxel.
        bev = torch.zeros(cells + 1, self.context_channels, device=vol.device)
        bev = bev.index_add_(0, idx, vol.reshape(-1, self.context_channels).float())[:cells]
        # (B, H, W, z * Cctx) viewed as NCHW: a channels-last tensor with z-major channels.
        bev = bev.view(bsz, g.H, g.W, self.z_bins * self.context_channels).permute(0, 3, 1, 2)
        return self.bev(bev)


def project_to_cells(
    xyz: torch.Tensor, lidar2img: torch.Tensor, image_hw, feat_hw, min_depth: float = 0.5
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where LiDAR-frame points (N, 3) fall in each camera's stride feature map: (C, N) flat cell
    indices (``fh * fw`` where a point is behind the camera, nearer than ``min_depth`` or outside
    the image) and (C, N) camera depths, for lidar2img (C, 4, 4) in the pixels of ``image_hw``.
    A pixel u belongs to the cell whose centre ``LiftSplat.frustum`` puts nearest to it."""
    (ih, iw), (fh, fw) = image_hw, feat_hw
    homo = torch.cat([xyz, torch.ones(len(xyz), 1, dtype=xyz.dtype, device=xyz.device)], 1)
    p = torch.einsum("cij,nj->cni", lidar2img.to(xyz.dtype), homo)
    z = p[..., 2]
    u = p[..., 0] / z.clamp(min=1e-6)
    v = p[..., 1] / z.clamp(min=1e-6)
    cu = torch.floor((u + 0.5) * fw / iw).long()
    cv = torch.floor((v + 0.5) * fh / ih).long()
    ok = (z > min_depth) & (cu >= 0) & (cu < fw) & (cv >= 0) & (cv < fh)
    return torch.where(ok, cv * fw + cu, torch.full_like(cu, fh * fw)), z


class CameraStream(nn.Module):
    """uint8 images (B, C, 3, H, W) + lidar2img (B, C, 4, 4) -> camera BEV (B, Cc, H, W)."""

    reads = frozenset({"camera", "calibration"})
    """The sensors (``fusionlab.corrupt.family.SENSORS``) whose data it reads: the images, and
    the calibration in the view transform only."""
    parts = {"image_features": frozenset({"camera"})}
    """Methods that read fewer sensors than the stream, by what they read."""

    def __init__(
        self,
        grid: BEVGrid,
        image_channels: Sequence[int] = (32, 64, 128, 256, 512),
        image_blocks: Sequence[int] = (1, 2, 2, 2, 2),
        neck_channels: int = 256,
        depth: Sequence[float] = (4.0, 45.0, 1.0),
        z_bins: int = 16,
        context_channels: int = 64,
        bev_channels: Sequence[int] = (1024, 512, 512, 256),
        channels_last: bool = False,
        depth_supervision: float = 0.0,
    ):
        super().__init__()
        if depth_supervision < 0:
            raise ValueError(
                f"backbone.camera.depth_supervision must be >= 0 (a loss weight), got "
                f"{depth_supervision}"
            )
        self.grid = grid
        self.channels_last = channels_last
        self.depth_supervision = float(depth_supervision)
        self.backbone = ImageBackbone(list(image_channels), list(image_blocks))
        self.neck = ImageNeck(self.backbone.out_channels, neck_channels)
        self.lss = LiftSplat(
            grid, neck_channels, list(depth), z_bins, context_channels, list(bev_channels)
        )
        self.out_channels = self.lss.out_channels
        self.register_buffer(
            "mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1) * 255, persistent=False
        )
        self.register_buffer(
            "std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1) * 255, persistent=False
        )
        init_weights(self)

    def forward(self, images: torch.Tensor, lidar2img: torch.Tensor, with_depth: bool = False):
        """The camera BEV; with ``with_depth`` also the depth net's output (``image_features``),
        for ``depth_loss``."""
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"Batch.images must be (B, C, 3, H, W), got {tuple(images.shape)}")
        if lidar2img.shape != (*images.shape[:2], 4, 4):
            raise ValueError(
                f"Batch.lidar2img must be (B, C, 4, 4) = {(*images.shape[:2], 4, 4)}, got "
                f"{tuple(lidar2img.shape)}"
            )
        lifted = self.image_features(images)
        bev = self.lss.splat(lifted, lidar2img.to(torch.float32), tuple(images.shape[-2:]))
        return (bev, lifted) if with_depth else bev

    def depth_targets(self, points: torch.Tensor, lidar2img: torch.Tensor, image_hw, feat_hw):
        """(B*C, fh*fw) depth bin of the nearest keyframe return (``Batch.points`` with dt 0)
        projected into each feature cell, -1 where none falls in the depth range."""
        lss = self.lss
        bsz, ncam = lidar2img.shape[:2]
        fh, fw = feat_hw
        nearest = torch.full((bsz, ncam, fh * fw + 1), float("inf"), device=points.device)
        keyframe = points[points[:, 5] == 0]
        for b in range(bsz):
            xyz = keyframe[keyframe[:, 0] == b, 1:4].float()
            cell, z = project_to_cells(xyz, lidar2img[b].float(), image_hw, feat_hw)
            nearest[b].scatter_reduce_(1, cell, z, "amin")
        nearest = nearest[..., :-1].reshape(bsz * ncam, fh * fw)
        k = torch.floor((nearest - lss.d_min) / lss.d_step)
        ok = torch.isfinite(k) & (k >= 0) & (k < lss.num_depth)
        return torch.where(ok, k, torch.full_like(k, -1)).long()

    def depth_loss(self, lifted: torch.Tensor, points: torch.Tensor, lidar2img: torch.Tensor,
                   image_hw) -> torch.Tensor:
        """Cross-entropy of the depth distribution against ``depth_targets``, the mean over the
        cells that have one (0 when none has)."""
        num_depth = self.lss.num_depth
        fh, fw = lifted.shape[-2:]
        target = self.depth_targets(points, lidar2img, tuple(image_hw), (fh, fw)).reshape(-1)
        logits = lifted[:, :num_depth].permute(0, 2, 3, 1).reshape(-1, num_depth).float()
        hit = target >= 0
        if not bool(hit.any()):
            return logits.sum() * 0.0
        return F.cross_entropy(logits[hit], target[hit])

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B*C, D + Cctx, fh, fw): each pixel's depth logits and context, all that the stream
        computes from the images before the view transform reads the calibration (so an
        evaluation under misalignment can reuse it: ``fusionlab.train.shared_eval``)."""
        bsz, ncam, _, ih, iw = images.shape
        x = images.reshape(bsz * ncam, 3, ih, iw)
        x = x.contiguous(memory_format=torch.channels_last) if self.channels_last else x
        x = (x.to(self.mean.dtype) - self.mean) / self.std
        return self.lss.depth_net(self.neck(self.backbone(x)))
