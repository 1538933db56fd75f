"""Visual encoders for the neural planners: a ResNet with GroupNorm, sized by config.

Why GroupNorm and not BatchNorm: PPO updates on minibatches of a few whole env sequences,
whose statistics are neither i.i.d. nor stable between rollout and update, and DD-PPO
would need synchronised BatchNorm across processes; habitat-baselines uses GroupNorm for
the same reasons. Why our own ResNet and not torchvision's: torchvision pulls a multi-GB
CUDA build here, and we need to choose the base width and block counts (the CPU preset is
the same network, narrower).

The encoder maps a (N, C, H, W) float image to a feature vector: the ResNet trunk, then a
3×3 "compression" convolution that brings the channels down so that the flattened map is
about `compressed_size` numbers (as habitat-baselines' ResNetEncoder does), then a linear
layer to `output_size`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ResNetEncoder", "StemMaxPool", "group_norm"]


def group_norm(channels: int, group_size: int = 8) -> nn.GroupNorm:
    """GroupNorm with groups of about `group_size` channels (at least one group)."""
    groups = max(1, channels // group_size)
    while channels % groups:
        groups -= 1
    return nn.GroupNorm(groups, channels)


class StemMaxPool(nn.Module):
    """``nn.MaxPool2d(3, 2, 1)``, the ResNet stem's pool, with the same outputs bit for bit.

    Without gradients (rollouts, evaluation, a robot) it takes the maximum of three strided
    row views, then of three column views, of the map padded with -inf: PyTorch's CPU
    ``max_pool2d`` is several times slower on the maps a stem pools (a paper-preset stem's
    large map, a batch of the CPU preset's small ones; level on a single small map;
    docs/benchmarks.md, "PPO training"). With gradients it is ``max_pool2d``, whose
    backward is cheaper than that of four ``maximum`` calls."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() and x.requires_grad:
            return F.max_pool2d(x, 3, 2, 1)
        p = F.pad(x, (1, 1, 1, 1), value=float("-inf"))
        r = torch.maximum(torch.maximum(p[:, :, 0:-2:2], p[:, :, 1:-1:2]), p[:, :, 2::2])
        return torch.maximum(torch.maximum(r[..., 0:-2:2], r[..., 1:-1:2]), r[..., 2::2])


class BasicBlock(nn.Module):
    """ResNet's two-convolution residual block (ResNet18/34), GroupNorm in place of BN."""

    def __init__(self, in_ch: int, out_ch: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_ch)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_ch != out_ch:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), group_norm(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class ResNetEncoder(nn.Module):
    """ResNet trunk (`blocks` per stage, ResNet18 = (2, 2, 2, 2)) + compression + linear.

    input_shape: (C, H, W) of the images it will see (fixes the flattened size).
    """

    def __init__(
        self,
        input_shape: Sequence[int],
        base_width: int = 32,
        blocks: Sequence[int] = (2, 2, 2, 2),
        compressed_size: int = 2048,
        output_size: int = 512,
    ) -> None:
        super().__init__()
        c, h, w = (int(v) for v in input_shape)
        if min(c, h, w) < 1 or base_width < 1 or not blocks or min(blocks) < 1:
            raise ValueError(
                f"ResNetEncoder needs positive input_shape, base_width and blocks, got "
                f"{tuple(input_shape)}, {base_width}, {tuple(blocks)}"
            )
        layers: list[nn.Module] = [
            nn.Conv2d(c, base_width, 7, 2, 3, bias=False),
            group_norm(base_width),
            nn.ReLU(inplace=True),
            StemMaxPool(),
        ]
        ch = base_width
        for stage, n in enumerate(blocks):
            out = base_width * 2**stage
            for j in range(n):
                layers.append(BasicBlock(ch, out, 2 if (j == 0 and stage > 0) else 1))
                ch = out
        self.trunk = nn.Sequential(*layers)
        with torch.no_grad():
            _, tc, th, tw = self.trunk(torch.zeros(1, c, h, w)).shape
        comp = max(1, round(compressed_size / (th * tw)))
        self.compression = nn.Sequential(
            nn.Conv2d(tc, comp, 3, 1, 1, bias=False), group_norm(comp), nn.ReLU(inplace=True)
        )
        self.feature_shape = (comp, th, tw)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(comp * th * tw, output_size), nn.ReLU())
        self.output_size = output_size
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
        # Zero the last norm of each residual branch: each block starts as the identity,
        # which keeps a deep trunk trainable with PPO's small, noisy gradients.
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.norm2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.compression(self.trunk(x)))
