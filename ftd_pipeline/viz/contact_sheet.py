"""PNG contact sheets, so a person can see what a dataset holds."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ftd_pipeline.errors import FtdError

SCALE = 2  # 84x84 frames are too small to judge at 1:1
LABEL_WIDTH = 110


def _palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.integers(64, 256, size=(n, 3), dtype=np.uint8)


def colour_ids(ids: np.ndarray, labels: dict) -> np.ndarray:
    """Agent and target geoms in distinct colours, floor dark grey, other scene grey, sky black."""
    kinds = labels["labels"]
    table = np.zeros((len(kinds) + 1, 3), dtype=np.uint8)  # row 0: sky
    colours = _palette(len(kinds))
    for geom, kind in enumerate(kinds):
        table[geom + 1] = colours[geom] if kind in ("agent", "target") else (60, 60, 60) if kind == "floor" else (120, 120, 120)
    return table[ids.astype(np.intp) + 1]


def _row(title: str, tiles: list[np.ndarray], captions: list[str] | None = None) -> np.ndarray:
    tiles = [cv2.resize(t, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_NEAREST) for t in tiles]
    for tile, caption in zip(tiles, captions or []):
        if caption:
            cv2.rectangle(tile, (0, 0), (8 * len(caption) + 4, 16), (255, 255, 255), -1)
            cv2.putText(tile, caption, (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    strip = np.concatenate([np.pad(t, ((2, 2), (2, 2), (0, 0)), constant_values=255) for t in tiles], axis=1)
    label = np.full((strip.shape[0], LABEL_WIDTH, 3), 255, dtype=np.uint8)
    cv2.putText(label, title, (6, strip.shape[0] // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([label, strip], axis=1)


def write_sheet(rows: list[tuple], out: Path, title: str) -> Path:
    """Stack labelled rows of RGB tiles (title, tiles[, captions]) under a title line and write a PNG."""
    body = np.concatenate([_row(*row) for row in rows], axis=0)
    header = np.full((28, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(header, title, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(np.concatenate([header, body]), cv2.COLOR_RGB2BGR)):
        raise FtdError(f"cannot write {out}")
    return out


def _sampled_frames(root: Path, episode: int, frames: int):
    """Evenly spaced steps of an episode and their distracted frames, read through LeRobot."""
    from ftd_pipeline.data import dataset as ds

    root = Path(root)
    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (run `ftd collect --out {root}` first)")
    if frames < 1:
        raise FtdError(f"--frames must be at least 1 (got {frames})")
    dataset = ds.load(root)
    if not 0 <= episode < dataset.meta.total_episodes:
        raise FtdError(f"episode {episode} is not in {root} (it has {dataset.meta.total_episodes} episodes)")
    start = int(dataset.meta.episodes[episode]["dataset_from_index"])
    end = int(dataset.meta.episodes[episode]["dataset_to_index"])
    steps = np.unique(np.linspace(0, end - start - 1, frames).round().astype(int))
    images = [
        (dataset[start + int(t)][ds.IMAGE_KEY].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for t in steps
    ]
    return steps, images


def episode_sheet(root: Path, episode: int, frames: int, out: Path) -> Path:
    """Distracted frames, the clean render and the ground truth of `frames` evenly spaced steps."""
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data import ground_truth

    steps, images = _sampled_frames(root, episode, frames)
    ids, clean = ground_truth.read_episode(root, episode)
    labels = ground_truth.labels(root)
    relevant = ground_truth.relevant_mask(ids[steps], labels["relevant_ids"])
    rows = [
        ("distracted", images),
        ("clean", list(clean[steps])),
        ("ground truth", [colour_ids(i, labels) for i in ids[steps]]),
        ("relevant", [np.where(m[..., None], img, img // 4) for m, img in zip(relevant, images)]),
    ]
    task = ds.read_collect_config(root).get("task", "?")
    return write_sheet(rows, out, f"{Path(root).name}  task {task}  episode {episode}  steps {', '.join(map(str, steps))}")


def masked_tiles(image: np.ndarray, masks: np.ndarray, valid: np.ndarray) -> list[np.ndarray]:
    """Each segment's pixels on black; empty slots grey."""
    return [np.where(m[..., None], image, 0).astype(np.uint8) if v else np.full_like(image, 128)
            for m, v in zip(masks, valid)]


def segments_sheet(root: Path, episode: int, frames: int, backend: str, out: Path) -> Path:
    """The paper's Figure 2 rows: the frame, each filtered segment, the ground-truth agent."""
    from ftd_pipeline.data import ground_truth
    from ftd_pipeline.segment.report import filtered_episode, find_cache, task_filter

    steps, images = _sampled_frames(root, episode, frames)
    cache = find_cache(root, backend)
    if episode not in cache.episodes():
        raise FtdError(f"episode {episode} is not in the {backend} cache; run `ftd segment {root} --backend {backend}`")
    mask_filter = task_filter(root)
    masks, valid = filtered_episode(cache, episode, mask_filter)
    ids = ground_truth.read_episode(root, episode)[0]
    agent = ground_truth.relevant_mask(ids, ground_truth.labels(root)["relevant_ids"])
    rows = []
    for t, image in zip(steps, images):
        tiles = [image, *masked_tiles(image, masks[t], valid[t]), np.where(agent[t][..., None], image, 0).astype(np.uint8)]
        rows.append((f"t={t}", tiles))
    title = (f"{Path(root).name}  episode {episode}  {backend} ({cache.id})  columns: frame | "
             f"{mask_filter.k} filtered segments | ground-truth agent")
    return write_sheet(rows, out, title)


def attention_sheet(root: Path, checkpoint: Path, frames: int, out: Path, episode: int | None = None) -> Path:
    """The paper's Figure 2 rows for a trained selector: distracted input, each segment with its
    attention weight, the selected frame."""
    import torch

    from ftd_pipeline.data.offline import build_store
    from ftd_pipeline.train.pretrain import check_compatible, load_checkpoint, model_from_checkpoint
    from ftd_pipeline.data import dataset as ds

    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (run `ftd collect --out {root}` first)")
    payload = load_checkpoint(Path(checkpoint))
    total = ds.committed_episodes(Path(root))
    image_shape = json.loads((Path(root) / ds.INFO).read_text())["features"][ds.IMAGE_KEY]["shape"][:2]
    check_compatible(payload, ds.read_collect_config(root)["task"], image_shape, checkpoint)
    if episode is None:  # a held-out episode when the checkpoint names one in this dataset
        episode = next((e for e in payload.get("episodes", {}).get("val", []) if e < total), 0)
    if not 0 <= episode < total:
        raise FtdError(f"episode {episode} is not in {root} (it has {total} episodes)")
    store = build_store(root, payload["config"]["backend"], payload["config"].get("checkpoint"),
                        episodes=[episode], quiet=True)
    model = model_from_checkpoint(payload).eval()
    t = np.unique(np.linspace(0, len(store.frames) - 1, frames).round().astype(int))
    with torch.no_grad():
        obs = store.observation(t)
        selected, attention = model.selector(obs["frames"], obs["masks"], obs["valid"])
    rows, all_masks = [], store.unpack_masks(t)
    for i, step in enumerate(t):
        image = store.frames[step]
        masks, valid, weights = all_masks[i], store.valid[step], attention[i, -1].numpy()
        chosen = (selected[i, -1].permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)
        captions = [""] + [f"{w:.2f}" if v else "" for w, v in zip(weights, valid)] + ["selected"]
        rows.append((f"t={step}", [image, *masked_tiles(image, masks, valid), chosen], captions))
    title = (f"{Path(root).name}  episode {episode}  selector {Path(checkpoint).name} (step {payload['step']})  "
             f"columns: input | segments with attention | selected frame")
    return write_sheet(rows, out, title)
