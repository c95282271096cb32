"""The self-supervised heads: reward prediction and inverse dynamics (FTD, eta2 and eta3)."""

from __future__ import annotations

import torch
from torch import nn


def mlp(inputs: int, hidden: int, outputs: int, depth: int = 2) -> nn.Sequential:
    layers, width = [], inputs
    for _ in range(depth):
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    return nn.Sequential(*layers, nn.Linear(width, outputs))


class RewardHead(nn.Module):
    """r_t from (h_t, a_t): [feature + |A| -> 1024 -> 1024 -> 1]."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: int = 1024):
        super().__init__()
        self.net = mlp(feature_dim + action_dim, hidden, 1)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([h, action], dim=1)).squeeze(1)


class InverseDynamicsHead(nn.Module):
    """a_t from (h_t, h_t+1): [2 * feature -> 1024 -> 1024 -> |A|], squashed to the action range."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: int = 1024):
        super().__init__()
        self.net = mlp(2 * feature_dim, hidden, action_dim)

    def forward(self, h: torch.Tensor, h_next: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(torch.cat([h, h_next], dim=1)))
