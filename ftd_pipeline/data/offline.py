"""The offline store: a segmented dataset in memory, compactly, for the selector's training.

One uint8 frame per step and its k filtered masks bit-packed; masked images are never
stored (FTD's replay keeps 30 masked 84x84 images per frame). Frame stacks and next
observations are built by index and never cross an episode boundary.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from ftd_pipeline.errors import FtdError


@dataclass
class OfflineStore:
    frames: np.ndarray  # (N, H, W, 3) uint8
    masks: np.ndarray  # (N, k, ceil(H*W/8)) uint8, bit-packed filtered masks
    valid: np.ndarray  # (N, k) bool
    actions: np.ndarray  # (N, A) float32
    rewards: np.ndarray  # (N,) float32
    episode: np.ndarray  # (N,) int32
    start: np.ndarray  # (N,) int64: index of the first step of the step's episode
    agent: np.ndarray  # (N, ceil(H*W/8)) uint8: ground-truth agent pixels, for evaluation only
    frame_stack: int = 3
    cache_id: str = ""  # the segment cache the masks came from
    fingerprint: dict | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.frames.shape[1:3]

    @property
    def k(self) -> int:
        return self.valid.shape[1]

    def training_bytes_per_step(self) -> int:
        """What training needs per stored step (the evaluation-only ground truth excluded)."""
        arrays = (self.frames, self.masks, self.valid, self.actions, self.rewards, self.episode, self.start)
        return int(sum(a.nbytes for a in arrays) / len(self.frames))

    def transitions(self, episodes=None) -> np.ndarray:
        """Indices t whose next step t+1 is in the same episode (optionally only these episodes)."""
        t = np.arange(len(self.frames) - 1)
        keep = self.episode[t] == self.episode[t + 1]
        if episodes is not None:
            keep &= np.isin(self.episode[t], list(episodes))
        return t[keep]

    def stack(self, t: np.ndarray) -> np.ndarray:
        """(B, S) indices of the frame stack ending at t, repeating the episode's first frame."""
        offsets = np.arange(-self.frame_stack + 1, 1)
        return np.maximum(t[:, None] + offsets[None], self.start[t][:, None])

    def unpack_masks(self, index: np.ndarray) -> np.ndarray:
        h, w = self.shape
        return np.unpackbits(self.masks[index], axis=-1, count=h * w).reshape(*index.shape, self.k, h, w).astype(bool)

    def observation(self, t: np.ndarray, device="cpu") -> dict:
        index = self.stack(t)
        frames = torch.from_numpy(self.frames[index]).to(device).permute(0, 1, 4, 2, 3).float().div_(255)
        return {
            "frames": frames,
            "masks": torch.from_numpy(self.unpack_masks(index)).to(device),
            "valid": torch.from_numpy(self.valid[index]).to(device),
        }

    def batch(self, t: np.ndarray, device="cpu") -> dict:
        """Transitions (o_t, a_t, r_t, o_t+1) as tensors."""
        now, nxt = self.observation(t, device), self.observation(t + 1, device)
        return {
            **now,
            **{f"next_{key}": value for key, value in nxt.items()},
            "action": torch.from_numpy(self.actions[t]).to(device),
            "reward": torch.from_numpy(self.rewards[t]).to(device),
        }

    def agent_masks(self, index: np.ndarray) -> np.ndarray:
        h, w = self.shape
        return np.unpackbits(self.agent[index], axis=-1, count=h * w).reshape(*index.shape, h, w).astype(bool)


def split_episodes(episodes: list[int], val_fraction: float) -> tuple[list[int], list[int]]:
    """The last episodes are held out for validation (at least one each way when possible)."""
    n_val = max(1, round(val_fraction * len(episodes))) if len(episodes) > 1 and val_fraction > 0 else 0
    return episodes[: len(episodes) - n_val], episodes[len(episodes) - n_val :]


def build_store(root, backend: str = "felzenszwalb", checkpoint: str | None = None, mask_filter=None,
                frame_stack: int = 3, episodes=None, quiet: bool = False) -> OfflineStore:
    """Read a segmented dataset: LeRobot frames, segments through the segmentation service."""
    from ftd_pipeline.cache.service import SegmentationService
    from ftd_pipeline.cache.store import list_caches
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data import ground_truth
    from ftd_pipeline.segment.report import task_filter
    from ftd_pipeline.segment.stage import SegmenterSpec

    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (make one with `ftd collect --out {root}`)")
    segmenter = SegmenterSpec(backend=backend, checkpoint=checkpoint).build()
    service = SegmentationService(root, segmenter, mask_filter or task_filter(root), write_back=False)
    if service.cache.id not in {cid for cid, _ in list_caches(root)}:
        raise FtdError(f"{root} has no segment cache for backend {backend!r} with these settings; make it with "
                       f"`ftd segment {root} --backend {backend}`")
    dataset = ds.load(root)
    labels = ground_truth.labels(root)
    parts = {key: [] for key in ("frames", "masks", "valid", "actions", "rewards", "episode", "start", "agent")}
    offset = 0
    episodes = range(dataset.meta.total_episodes) if episodes is None else episodes
    for episode in tqdm(episodes, desc="load dataset", unit="episode", disable=quiet or None):
        frames = ds.episode_frames(dataset, episode)
        ids = ground_truth.read_episode(root, episode)[0]
        masks, valid = service.filtered(frames, keys=[(episode, t) for t in range(len(frames))], ids=ids, labels=labels)
        start, end = int(dataset.meta.episodes[episode]["dataset_from_index"]), int(dataset.meta.episodes[episode]["dataset_to_index"])
        rows = dataset.hf_dataset.select(range(start, end)).with_format("numpy")
        parts["frames"].append(frames)
        parts["masks"].append(np.packbits(masks.reshape(*masks.shape[:2], -1), axis=-1))
        parts["valid"].append(valid)
        parts["actions"].append(np.asarray(rows["action"], dtype=np.float32))
        parts["rewards"].append(np.asarray(rows["next.reward"], dtype=np.float32).reshape(-1))
        parts["episode"].append(np.full(len(frames), episode, np.int32))
        parts["start"].append(np.full(len(frames), offset, np.int64))
        parts["agent"].append(np.packbits(ground_truth.relevant_mask(ids, labels["relevant_ids"]).reshape(len(ids), -1), axis=-1))
        offset += len(frames)
    if service.misses:
        print(f"note: {service.misses} of {offset} frames were not in the {backend} cache and were segmented live",
              file=sys.stderr)
    return OfflineStore(**{key: np.concatenate(value) for key, value in parts.items()}, frame_stack=frame_stack,
                        cache_id=service.cache.id, fingerprint=service.cache.fingerprint)
