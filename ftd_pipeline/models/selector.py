"""The attention selector: which segments of a frame does the agent look at?

A token CNN, shared by the query and the keys, embeds the full frame (query) and each
segment (keys) into `embed_dim` tokens; `heads` linear query/key projections score the
segments with softmax(q.k / sqrt(d)) over the k slots (empty slots get zero attention);
the heads' attention is averaged, and the selected frame is the attention-weighted sum
of the segments' pixels. One selected frame per stacked frame.

Two token encoders:
- "faithful" (the paper's): the CNN runs on the full frame and on every masked segment
  image, k+1 passes per frame;
- "pooled" (fast): one CNN pass per frame, and each segment's token is the feature map
  averaged under its (downsampled) mask; about k+1 times less convolution.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

TOKEN_ENCODERS = ("faithful", "pooled")


class FaithfulTokens(nn.Module):
    def __init__(self, embed_dim: int, image_size: int, filters: int = 32):
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(3, filters, 3, stride=2), nn.ReLU(),
            nn.Conv2d(filters, filters, 3, stride=2), nn.ReLU(),
            nn.Conv2d(filters, filters, 3, stride=1), nn.ReLU(),
        )
        with torch.no_grad():
            flat = self.cnn(torch.zeros(1, 3, image_size, image_size)).numel()
        self.head = nn.Sequential(nn.Linear(flat, embed_dim), nn.LayerNorm(embed_dim))

    def forward(self, frames: torch.Tensor, masks: torch.Tensor):
        """frames (N, 3, H, W), masks (N, k, H, W) -> query (N, D), keys (N, k, D)."""
        n, k = masks.shape[:2]
        segments = frames[:, None] * masks[:, :, None]  # (N, k, 3, H, W): each segment's pixels
        images = torch.cat([frames[:, None], segments], dim=1).flatten(0, 1)
        tokens = self.head(self.cnn(images - 0.5).flatten(1)).view(n, k + 1, -1)
        return tokens[:, 0], tokens[:, 1:]


class PooledTokens(nn.Module):
    def __init__(self, embed_dim: int, image_size: int, filters: int = 32):
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(3, filters, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(filters, filters, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(filters, 2 * filters, 3, stride=1, padding=1), nn.ReLU(),
        )
        self.head = nn.Sequential(nn.Linear(2 * filters, embed_dim), nn.LayerNorm(embed_dim))

    def forward(self, frames: torch.Tensor, masks: torch.Tensor):
        features = self.cnn(frames - 0.5)  # (N, C, h, w)
        weights = F.adaptive_avg_pool2d(masks.float(), features.shape[-2:])  # (N, k, h, w): mask fraction
        pooled = torch.einsum("nchw,nkhw->nkc", features, weights) / weights.sum((-2, -1))[..., None].clamp_min(1e-6)
        return self.head(features.mean((-2, -1))), self.head(pooled)


class AttentionSelector(nn.Module):
    def __init__(self, embed_dim: int = 128, heads: int = 4, token_encoder: str = "faithful", image_size: int = 84):
        super().__init__()
        if token_encoder not in TOKEN_ENCODERS:
            raise ValueError(f"token encoder must be one of {TOKEN_ENCODERS}")
        self.tokens = (FaithfulTokens if token_encoder == "faithful" else PooledTokens)(embed_dim, image_size)
        self.heads = heads
        self.query = nn.Linear(embed_dim, embed_dim)
        self.key = nn.Linear(embed_dim, embed_dim)

    def forward(self, frames: torch.Tensor, masks: torch.Tensor, valid: torch.Tensor):
        """frames (B, S, 3, H, W) in [0, 1]; masks (B, S, k, H, W) bool; valid (B, S, k) bool.

        Returns the selected frames (B, S, 3, H, W) and the attention (B, S, k).
        """
        b, s, k = masks.shape[:3]
        flat_frames = frames.flatten(0, 1)
        flat_masks = masks.flatten(0, 1)
        query, keys = self.tokens(flat_frames, flat_masks)
        n, d = query.shape[0], query.shape[1] // self.heads
        q = self.query(query).view(n, self.heads, 1, d)
        kk = self.key(keys).view(n, k, self.heads, d).transpose(1, 2)  # (N, heads, k, d)
        logits = (q * kk).sum(-1) / math.sqrt(d)  # (N, heads, k)
        logits = logits.masked_fill(~valid.flatten(0, 1)[:, None], float("-inf"))
        attention = logits.softmax(-1).mean(1)  # averaged over heads
        # sum_i A_i * (frame * mask_i) = frame * sum_i A_i * mask_i: no k masked copies needed.
        selected = flat_frames * torch.einsum("nk,nkhw->nhw", attention, flat_masks.to(attention.dtype))[:, None]
        return selected.view(b, s, *selected.shape[1:]), attention.view(b, s, k)
