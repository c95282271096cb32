"""Ground truth beside the dataset: `ground_truth.zarr`, one group per episode.

Each episode group holds `ids` (T, H, W) int16, the geom id of every pixel (-1 = sky), and
`clean` (T, H, W, 3) uint8, the frame before the background went in. The root group's
attributes name every geom id and list the task-relevant ones. One chunk per array per
episode keeps the file count small.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import zarr

STORE = "ground_truth.zarr"


def episode_group(episode: int) -> str:
    return f"episode_{episode:06d}"


def write_episode(root: Path, episode: int, ids: np.ndarray, clean: np.ndarray, labels: dict) -> None:
    """Written to a staging store, then renamed into place: a reader never sees half an episode."""
    store = Path(root) / STORE
    if not (store / "zarr.json").is_file():
        zarr.open_group(store, mode="w", attributes=labels)
    final = store / episode_group(episode)
    staging = store / f".staging_{episode_group(episode)}"
    shutil.rmtree(staging, ignore_errors=True)
    group = zarr.open_group(staging, mode="w", attributes={"frames": int(len(ids))})
    group.create_array("ids", data=np.ascontiguousarray(ids, dtype=np.int16), chunks=ids.shape)
    group.create_array("clean", data=np.ascontiguousarray(clean, dtype=np.uint8), chunks=clean.shape)
    shutil.rmtree(final, ignore_errors=True)
    staging.rename(final)


def labels(root: Path) -> dict:
    return dict(zarr.open_group(Path(root) / STORE, mode="r").attrs)


def read_episode(root: Path, episode: int) -> tuple[np.ndarray, np.ndarray]:
    """(ids, clean) of one episode."""
    group = zarr.open_group(Path(root) / STORE / episode_group(episode), mode="r")
    return group["ids"][:], group["clean"][:]


def relevant_mask(ids: np.ndarray, relevant_ids: list[int]) -> np.ndarray:
    """Boolean mask of task-relevant pixels (agent and target)."""
    return np.isin(ids, np.asarray(relevant_ids, dtype=ids.dtype))

