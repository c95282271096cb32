"""The decision encoder: DMC-GB's shared CNN and its projection (drqv2/DMC-GB style)."""

from __future__ import annotations

import torch
from torch import nn


class SharedCNN(nn.Module):
    """`layers` 3x3 convolutions of `filters` channels, the first with stride 2, ReLU between."""

    def __init__(self, in_channels: int, layers: int = 11, filters: int = 32):
        super().__init__()
        convs = [nn.Conv2d(in_channels, filters, 3, stride=2)]
        for _ in range(layers - 1):
            convs += [nn.ReLU(), nn.Conv2d(filters, filters, 3, stride=1)]
        self.net = nn.Sequential(*convs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Encoder(nn.Module):
    """Stacked selected frames (B, 3*S, H, W) in [0, 1] -> (B, feature_dim) in [-1, 1]."""

    def __init__(self, frame_stack: int = 3, image_size: int = 84, layers: int = 11, filters: int = 32,
                 feature_dim: int = 100):
        super().__init__()
        self.cnn = SharedCNN(3 * frame_stack, layers, filters)
        with torch.no_grad():
            flat = self.cnn(torch.zeros(1, 3 * frame_stack, image_size, image_size)).numel()
        self.projection = nn.Sequential(nn.Linear(flat, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())
        self.feature_dim = feature_dim

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.projection(self.cnn(frames - 0.5).flatten(1))
