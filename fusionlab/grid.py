"""The one BEV grid definition shared by every stream (LiDAR canvas, camera splat, head, plots)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BEVGrid:
    """An axis-aligned BEV grid in the LiDAR frame; tensors are (B, C, H, W), H along y, W along x.

    ``cell`` is the size of one output BEV cell in metres; the LiDAR pillars are half of it (the
    pillar canvas is downsampled by 2 in the backbone, as in PointPillars/SECOND).
    """

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    z_min: float
    z_max: float
    cell: float

    def __post_init__(self) -> None:
        if self.cell <= 0:
            raise ValueError(f"backbone.bev_cell must be positive, got {self.cell}")
        if not (self.x_max > self.x_min and self.y_max > self.y_min and self.z_max > self.z_min):
            raise ValueError(f"data.bev_range / data.z_range must be increasing, got {self}")
        for name, span in (("x", self.x_max - self.x_min), ("y", self.y_max - self.y_min)):
            n = span / self.cell
            if abs(n - round(n)) > 1e-6:
                raise ValueError(f"data.bev_range {name} span {span} is not a multiple of bev_cell {self.cell}")

    @property
    def W(self) -> int:  # noqa: N802 - the tensor axis name
        return round((self.x_max - self.x_min) / self.cell)

    @property
    def H(self) -> int:  # noqa: N802
        return round((self.y_max - self.y_min) / self.cell)

    @property
    def pillar(self) -> float:
        return self.cell / 2

    @classmethod
    def from_config(cls, bev_range, z_range, cell: float) -> BEVGrid:
        x0, y0, x1, y1 = (float(v) for v in bev_range)
        z0, z1 = (float(v) for v in z_range)
        return cls(x0, y0, x1, y1, z0, z1, float(cell))
