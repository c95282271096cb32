"""`ftd focus-report`: how well a cached segmenter's filtered segments find the agent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ftd_pipeline.cache.store import SegmentCache, list_caches
from ftd_pipeline.errors import FtdError
from ftd_pipeline.segment.mask_filter import MaskFilter
from ftd_pipeline.train import focus


def find_cache(root: Path, backend: str, cache_id: str | None = None) -> SegmentCache:
    """The cache of `backend` in a dataset (or the one named by `cache_id`)."""
    caches = [(cid, fp) for cid, fp in list_caches(root) if fp.get("backend") == backend and (cache_id in (None, cid))]
    if not caches:
        raise FtdError(f"{root} has no segment cache for backend {backend!r}; make it with "
                       f"`ftd segment {root} --backend {backend}`")
    if len(caches) > 1:
        raise FtdError(f"{root} has {len(caches)} {backend} caches ({', '.join(c for c, _ in caches)}); "
                       f"pick one with --cache")
    return SegmentCache(root, caches[0][1])


def task_filter(root: Path, **overrides) -> MaskFilter:
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.envs.tasks import get_task

    return MaskFilter.for_task(get_task(ds.read_collect_config(root)["task"]), **overrides)


def filtered_episode(cache: SegmentCache, episode: int, mask_filter: MaskFilter) -> tuple[np.ndarray, np.ndarray]:
    cached = cache.read_episode(episode)
    results = [mask_filter(cached.segments(t), cached.shape) for t in range(len(cached))]
    return np.stack([r.masks for r in results]), np.stack([r.valid for r in results])


def focus_report(root: Path, backend: str, cache_id: str | None = None, **filter_overrides) -> dict:
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data import ground_truth

    root = Path(root)
    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (make one with `ftd collect --out {root}`)")
    cache = find_cache(root, backend, cache_id)
    mask_filter = task_filter(root, **filter_overrides)
    relevant = ground_truth.labels(root)["relevant_ids"]
    per_frame, segment_counts, hidden = [], [], 0
    committed = ds.committed_episodes(root)
    for episode in [e for e in cache.episodes() if e < committed]:
        masks, valid = filtered_episode(cache, episode, mask_filter)
        agent = ground_truth.relevant_mask(ground_truth.read_episode(root, episode)[0], relevant)
        visible = agent.any(axis=(1, 2))
        hidden += int((~visible).sum())
        per_frame.append(focus.segmenter_focus(masks[visible], valid[visible], agent[visible]))
        segment_counts.append(valid.sum(axis=1))
    if not per_frame:
        raise FtdError(f"the {backend} cache of {root} holds no episodes; run `ftd segment {root} --backend {backend}`")
    return {
        "task": ds.read_collect_config(root).get("task"),
        "backend": backend,
        "cache": cache.id,
        "filter": mask_filter.to_dict(),
        **focus.summarise(per_frame),
        "segments_per_frame": float(np.concatenate(segment_counts).mean()),
        "frames_without_agent": hidden,
    }


def format_table(reports: list[dict]) -> str:
    header = "| task | backend | frames | segmenter success | coverage | best purity | segments/frame |"
    rows = [header, "|---|---|---|---|---|---|---|"]
    for r in reports:
        rows.append(f"| {r['task']} | {r['backend']} | {r['frames']} | {r['segmenter_success']:.3f} | "
                    f"{r['coverage']:.3f} | {r['best_purity']:.3f} | {r['segments_per_frame']:.2f} |")
    return "\n".join(rows)
