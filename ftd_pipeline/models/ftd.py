"""FTD's networks together: selector -> encoder -> self-supervised heads; every size a config value."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ftd_pipeline.models.encoder import Encoder
from ftd_pipeline.models.heads import InverseDynamicsHead, RewardHead
from ftd_pipeline.models.selector import AttentionSelector


@dataclass
class ModelConfig:
    action_dim: int
    frame_stack: int = 3
    image_size: int = 84
    k: int = 9
    embed_dim: int = 128
    heads: int = 4
    token_encoder: str = "faithful"
    encoder_layers: int = 11
    encoder_filters: int = 32
    feature_dim: int = 100
    hidden_dim: int = 1024

    def to_dict(self) -> dict:
        return asdict(self)


class FTDModel(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.selector = AttentionSelector(config.embed_dim, config.heads, config.token_encoder, config.image_size)
        self.encoder = Encoder(config.frame_stack, config.image_size, config.encoder_layers, config.encoder_filters,
                               config.feature_dim)
        self.reward_head = RewardHead(config.feature_dim, config.action_dim, config.hidden_dim)
        self.inverse_head = InverseDynamicsHead(config.feature_dim, config.action_dim, config.hidden_dim)

    def encode(self, frames: torch.Tensor, masks: torch.Tensor, valid: torch.Tensor):
        """Stacks (B, S, 3, H, W) -> features (B, feature_dim), attention (B, S, k), selected frames."""
        selected, attention = self.selector(frames, masks, valid)
        return self.encoder(selected.flatten(1, 2)), attention, selected

    def losses(self, batch: dict) -> dict:
        """FTD's L_reward and L_dynamic on a batch of transitions (o_t, a_t, r_t, o_t+1)."""
        h, attention, _ = self.encode(batch["frames"], batch["masks"], batch["valid"])
        h_next, _, _ = self.encode(batch["next_frames"], batch["next_masks"], batch["next_valid"])
        return {
            "reward": F.mse_loss(self.reward_head(h, batch["action"]), batch["reward"]),
            "dynamic": F.mse_loss(self.inverse_head(h, h_next), batch["action"]),
            "attention": attention,
        }
