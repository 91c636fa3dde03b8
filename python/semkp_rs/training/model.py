"""The keypoint networks: image crop (N,3,S,S) → one heatmap per keypoint (N,K,S/4,S/4).

Two architectures share this contract (and the ONNX metadata, decoding and channel ranges):

- ``hourglass``: the stacked hourglass (Newell et al. 2016) as the paper uses it, 2 stacks with
  intermediate supervision, trained from scratch with a foreground-weighted L2 loss on linear
  outputs — the reference architecture;
- ``lite0``: the ImageNet-pretrained EfficientNet-Lite0 encoder the detector uses
  (:mod:`semkp_rs.training.encoder`), a feature-pyramid decoder to stride 4 and sigmoid heatmaps
  trained with a foreground-weighted soft-target binary cross-entropy.

:func:`build_network` makes either from a plain-data config (``arch`` plus its fields), which is what
checkpoints store. The configs (:class:`HourglassConfig`, :class:`Lite0KeypointConfig`,
:func:`network_config`) are :mod:`semkp_rs.training.configs`', importable from here too.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from semkp_rs.training.configs import (  # the architectures' configs live there, without torch
    HourglassConfig,
    Lite0KeypointConfig,
    network_config,
)
from semkp_rs.training.encoder import LITE0_STAGES, Lite0Encoder, SeparableConv, pyramid_modules, top_down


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

    def loss(
        self, outputs: list[torch.Tensor], targets: torch.Tensor, foreground_weight: float
    ) -> torch.Tensor:
        """The training loss of :meth:`forward_all`'s outputs: :func:`weighted_l2_loss`."""
        return weighted_l2_loss(outputs, targets, foreground_weight)


def weighted_l2_loss(
    outputs: list[torch.Tensor], targets: torch.Tensor, foreground_weight: float = 0.0
) -> torch.Tensor:
    """Sum over stacks of the mean squared heatmap error (intermediate supervision).

    ``foreground_weight`` α weighs each pixel by ``1 + α·target``.
    """
    if not foreground_weight:
        return sum(F.mse_loss(o, targets) for o in outputs)
    w = 1.0 + foreground_weight * targets
    return sum((w * (o - targets) ** 2).mean() for o in outputs)


def weighted_bce_loss(
    logits: list[torch.Tensor], targets: torch.Tensor, foreground_weight: float = 0.0
) -> torch.Tensor:
    """Sum over outputs of the mean binary cross-entropy of sigmoid heatmaps against the soft
    Gaussian targets, each pixel weighted by ``1 + α·target``. Its gradient at a logit is
    ``σ(z) − target``, which does not vanish on the flat background as a sigmoid's L2 does."""
    w = 1.0 + foreground_weight * targets
    return sum(F.binary_cross_entropy_with_logits(z, targets, weight=w) for z in logits)


#: The lite0 heatmaps' starting bias: logit(0.01), near the mean target, so the first steps are
#: not spent pushing every background pixel down from 0.5.
LITE0_HEATMAP_PRIOR = 0.01


class Lite0Keypoints(nn.Module):
    """Image (N,3,S,S) ImageNet-normalised → sigmoid heatmaps (N, num_heatmaps, S/4, S/4)."""

    def __init__(self, config: Lite0KeypointConfig):
        super().__init__()
        self.config = config
        d = config.width
        self.encoder = Lite0Encoder()
        self.lateral, self.smooth = pyramid_modules(self.encoder, d)
        self.head = nn.Sequential(SeparableConv(d), SeparableConv(d))
        self.heatmap = nn.Conv2d(d, config.num_heatmaps, 1)
        nn.init.constant_(self.heatmap.bias, -math.log((1 - LITE0_HEATMAP_PRIOR) / LITE0_HEATMAP_PRIOR))
        bins = config.viewpoint_bins
        self.viewpoint = nn.Linear(LITE0_STAGES[-1][3], bins) if bins else None

    def logits(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(heatmap logits, azimuth-bin logits or None without a viewpoint head), one encoder pass."""
        features = self.encoder(x)
        heat = self.heatmap(self.head(top_down(features, self.lateral, self.smooth)))
        view = self.viewpoint(features[-1].mean(dim=(2, 3))) if self.viewpoint is not None else None
        return heat, view

    def forward_all(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The heatmap logits, as a one-element list (the trainer's interface)."""
        return [self.logits(x)[0]]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Heatmaps in [0, 1]: what inference uses (a peak's value is the keypoint's confidence)."""
        return torch.sigmoid(self.forward_all(x)[0])

    def forward_exported(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The ONNX graph's outputs: the heatmaps, then (with a viewpoint head) the azimuth bins'
        probabilities."""
        heat, view = self.logits(x)
        if view is None:
            return (torch.sigmoid(heat),)
        return torch.sigmoid(heat), torch.softmax(view, dim=1)

    def loss(
        self, outputs: list[torch.Tensor], targets: torch.Tensor, foreground_weight: float
    ) -> torch.Tensor:
        """The training loss of :meth:`forward_all`'s logits: :func:`weighted_bce_loss`."""
        return weighted_bce_loss(outputs, targets, foreground_weight)


#: Architecture name → (config class, network class).
ARCHITECTURES = {
    "hourglass": (HourglassConfig, StackedHourglass),
    "lite0": (Lite0KeypointConfig, Lite0Keypoints),
}


def build_network(config) -> nn.Module:
    """The network of an architecture config (or of its plain-data form)."""
    if isinstance(config, dict):
        config = network_config(config)
    return ARCHITECTURES[config.arch][1](config)
