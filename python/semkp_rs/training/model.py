"""Stacked hourglass network (Newell et al. 2016) as the paper uses it: 2 stacks, intermediate supervision."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class HourglassConfig:
    """Architecture. ``input_size`` must be 16·2ⁿ so the hourglass pools H/4 down to 4×4."""

    num_heatmaps: int
    input_size: int = 128
    width: int = 128
    stacks: int = 2

    def __post_init__(self):
        levels = math.log2(self.input_size / 16) if self.input_size >= 32 else -1
        if levels < 1 or levels != int(levels):
            raise ValueError(f"input_size must be 16·2ⁿ (32, 64, 128, 256, …), got {self.input_size}")
        if self.width < 8 or self.width % 2:
            raise ValueError(f"width must be an even number ≥ 8, got {self.width}")
        if self.num_heatmaps < 1 or self.stacks < 1:
            raise ValueError("num_heatmaps and stacks must be ≥ 1")

    @property
    def heatmap_size(self) -> int:
        return self.input_size // 4

    @property
    def depth(self) -> int:
        """Poolings from H/4 to the 4×4 lowest resolution."""
        return int(math.log2(self.heatmap_size / 4))

    def to_dict(self) -> dict:
        return asdict(self)


class Residual(nn.Module):
    """Pre-activation bottleneck: BN-ReLU-1×1(w/2)-BN-ReLU-3×3(w/2)-BN-ReLU-1×1(w), plus the skip."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        mid = cout // 2
        self.body = nn.Sequential(
            nn.BatchNorm2d(cin),
            nn.ReLU(inplace=True),
            nn.Conv2d(cin, mid, 1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, mid, 3, padding=1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, cout, 1),
        )
        self.skip = nn.Identity() if cin == cout else nn.Conv2d(cin, cout, 1)

    def forward(self, x):
        return self.body(x) + self.skip(x)


class Hourglass(nn.Module):
    """One hourglass: at each level a skip branch and a pooled branch, upsampled and added."""

    def __init__(self, depth: int, width: int):
        super().__init__()
        self.skip = Residual(width, width)
        self.down = Residual(width, width)
        self.inner = Hourglass(depth - 1, width) if depth > 1 else Residual(width, width)
        self.up = Residual(width, width)

    def forward(self, x):
        low = self.up(self.inner(self.down(F.max_pool2d(x, 2))))
        # size= (not scale_factor=) keeps the ONNX graph valid for any input size.
        return self.skip(x) + F.interpolate(low, size=x.shape[-2:], mode="nearest")


class StackedHourglass(nn.Module):
    """Image (N,3,S,S) normalised → heatmaps of every stack, each (N, num_heatmaps, S/4, S/4)."""

    def __init__(self, config: HourglassConfig):
        super().__init__()
        self.config = config
        w, k = config.width, config.num_heatmaps
        self.stem = nn.Sequential(
            nn.Conv2d(3, w // 2, 7, stride=2, padding=3),
            nn.BatchNorm2d(w // 2),
            nn.ReLU(inplace=True),
            Residual(w // 2, w // 2),
            nn.MaxPool2d(2),
            Residual(w // 2, w // 2),
            Residual(w // 2, w),
        )
        self.hourglasses = nn.ModuleList(Hourglass(config.depth, w) for _ in range(config.stacks))
        self.features = nn.ModuleList(
            nn.Sequential(Residual(w, w), nn.Conv2d(w, w, 1), nn.BatchNorm2d(w), nn.ReLU(inplace=True))
            for _ in range(config.stacks)
        )
        self.heads = nn.ModuleList(nn.Conv2d(w, k, 1) for _ in range(config.stacks))
        self.merge_features = nn.ModuleList(nn.Conv2d(w, w, 1) for _ in range(config.stacks - 1))
        self.merge_heatmaps = nn.ModuleList(nn.Conv2d(k, w, 1) for _ in range(config.stacks - 1))

    def forward_all(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Heatmaps after each stack (for intermediate supervision)."""
        x = self.stem(x)
        outputs = []
        for i in range(self.config.stacks):
            feat = self.features[i](self.hourglasses[i](x))
            heat = self.heads[i](feat)
            outputs.append(heat)
            if i < self.config.stacks - 1:
                x = x + self.merge_features[i](feat) + self.merge_heatmaps[i](heat)
        return outputs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The last stack's heatmaps: what inference uses."""
        return self.forward_all(x)[-1]
