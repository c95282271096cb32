"""`ftd segment`: segment every frame of a dataset once, into the Zarr cache.

The main process reads frames through LeRobot and checks what the cache already holds;
a pool of workers segments whole episodes and writes each one into the cache itself.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ftd_pipeline.cache.store import CacheCorrupt, SegmentCache, frame_hashes
from ftd_pipeline.devices import check_device
from ftd_pipeline.errors import FtdError
from ftd_pipeline.parallel import worker_pool

BACKENDS = ("felzenszwalb", "mobilesam", "oracle")


@dataclass
class SegmenterSpec:
    """Everything needed to build a segmenter (in this process or a worker)."""

    backend: str = "felzenszwalb"
    checkpoint: str | None = None
    device: str = "cpu"
    batch_size: int = 8
    sam_image_size: int = 1024
    points_per_side: int = 8
    half: bool = False

    def build(self):
        if self.backend not in BACKENDS:
            raise FtdError(f"unknown backend {self.backend!r}; choose one of: {', '.join(BACKENDS)}")
        if self.batch_size < 1:
            raise FtdError(f"--batch-size must be at least 1 (got {self.batch_size})")
        check_device(self.device)
        if self.backend == "felzenszwalb":
            from ftd_pipeline.segment.classical import FelzenszwalbSegmenter

            return FelzenszwalbSegmenter()
        if self.backend == "oracle":
            from ftd_pipeline.segment.oracle import OracleSegmenter

            return OracleSegmenter()
        from ftd_pipeline.segment.mobilesam import MobileSamSegmenter

        return MobileSamSegmenter(
            checkpoint=self.checkpoint, device=self.device, image_size=self.sam_image_size,
            points_per_side=self.points_per_side, half=self.half, batch_size=self.batch_size,
        )


def segment_frames(segmenter, frames: np.ndarray, ids=None, labels=None, batch_size: int = 8) -> list:
    """Segments of each frame, in batches; the oracle reads the ground truth instead of pixels."""
    if getattr(segmenter, "needs_ground_truth", False):
        if ids is None:
            raise FtdError("the oracle backend needs ground-truth ids for these frames")
        return segmenter.segment_ids(ids, labels)
    out = []
    for start in range(0, len(frames), batch_size):
        out.extend(segmenter.segment(frames[start : start + batch_size]))
    return out


@dataclass
class EpisodeJob:
    episode: int
    frames: np.ndarray
    hashes: np.ndarray
    source: dict
    ids: np.ndarray | None = None
    labels: dict | None = None
    reuse: object = None  # CachedEpisode whose frames still match, for a partial recompute
    recompute: np.ndarray | None = None  # (T,) bool: which frames to segment again


def run_job(segmenter, cache: SegmentCache, job: EpisodeJob, batch_size: int) -> int:
    """Segment an episode (or its stale frames) and write it to the cache; returns frames segmented."""
    todo = np.ones(len(job.frames), bool) if job.recompute is None else job.recompute
    index = np.flatnonzero(todo)
    fresh = segment_frames(
        segmenter, job.frames[index], None if job.ids is None else job.ids[index], job.labels, batch_size
    )
    segments = [None] * len(job.frames)
    for i, seg in zip(index, fresh):
        segments[i] = seg
    for i in np.flatnonzero(~todo):
        segments[i] = job.reuse.segments(int(i))
    cache.write_episode(job.episode, segments, job.hashes, job.frames.shape[1:3], job.source)
    return len(index)


# Per-process state of a pool worker.
_worker: dict = {}


def _init_worker(spec: SegmenterSpec, root: str, fingerprint: dict) -> None:
    _worker.update(segmenter=spec.build(), cache=SegmentCache(Path(root), fingerprint), batch_size=spec.batch_size)


def _work(job: EpisodeJob) -> tuple[int, int]:
    return job.episode, run_job(_worker["segmenter"], _worker["cache"], job, _worker["batch_size"])


def _plan(dataset_root: Path, cache: SegmentCache, total: int, force: bool, log) -> tuple[list, dict]:
    """Which episodes need work, and why; cached episodes are checked without reading frames."""
    from ftd_pipeline.data import dataset as ds

    counts = {"cached": 0, "new": 0, "corrupt": 0, "stale": 0, "forced": 0}
    plan = []
    cached = set(cache.episodes())
    for episode in range(total):
        if episode not in cached:
            plan.append((episode, "new"))
            continue
        if force:
            plan.append((episode, "forced"))
            continue
        try:
            attrs = cache.verify(episode)
        except CacheCorrupt as exc:
            log(f"cache: {exc}; recomputing episode {episode}")
            plan.append((episode, "corrupt"))
            continue
        if ds.sources_unchanged(dataset_root, attrs.get("source", {})):
            counts["cached"] += int(attrs["frames"])
        else:
            plan.append((episode, "check"))  # dataset files changed: compare frame hashes
    return plan, counts


def segment_dataset(root: Path, spec: SegmenterSpec, workers: int = 1, force: bool = False, quiet: bool = False) -> dict:
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data import ground_truth

    root = Path(root)
    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (make one with `ftd collect --out {root}`)")
    if workers < 1:
        raise FtdError(f"--workers must be at least 1 (got {workers})")
    segmenter = spec.build()
    cache = SegmentCache(root, segmenter.fingerprint())
    ds.recover(root)
    total = ds.committed_episodes(root)
    problems: list[str] = []

    def log(message: str) -> None:
        problems.append(message)
        print(message, file=sys.stderr)

    start = time.perf_counter()
    plan, counts = _plan(root, cache, total, force, log)
    summary = {"backend": spec.backend, "cache": cache.id, "episodes": total, "frames_segmented": 0}
    if plan:
        cache.ensure()
        dataset = ds.load(root)
        start = time.perf_counter()  # frames/s of the work, not of importing torch and LeRobot
        labels = ground_truth.labels(root) if spec.backend == "oracle" else None

        def jobs():
            for episode, reason in plan:
                frames = ds.episode_frames(dataset, episode)
                job = EpisodeJob(episode, frames, frame_hashes(frames), ds.episode_sources(dataset, episode),
                                 labels=labels)
                if labels is not None:
                    job.ids = ground_truth.read_episode(root, episode)[0]
                if reason == "check":
                    try:
                        old = cache.read_episode(episode)
                    except CacheCorrupt as exc:
                        log(f"cache: {exc}; recomputing episode {episode}")
                        reason, old = "corrupt", None
                    if old is not None:
                        same = (old.frame_hash == job.hashes).all(axis=1) if len(old) == len(frames) else np.zeros(len(frames), bool)
                        if not same.all():
                            log(f"cache: episode {episode}: {int((~same).sum())} frame(s) changed since they were "
                                f"segmented; recomputing them")
                        job.reuse, job.recompute = old, ~same
                        counts["stale"] += int((~same).sum())
                        counts["cached"] += int(same.sum())
                if reason in ("corrupt", "forced"):
                    counts[reason] += len(frames)
                yield job

        # Forked workers start at once; torch backends need spawn (a forked OpenMP runtime can hang).
        method = "fork" if spec.backend in ("felzenszwalb", "oracle") else "spawn"
        progress = tqdm(total=len(plan), desc=f"segment ({spec.backend})", unit="episode", disable=quiet or None)
        with worker_pool(workers, _init_worker, (spec, str(root), cache.fingerprint), method) as pool, progress:
            if pool is None:
                results = ((job.episode, run_job(segmenter, cache, job, spec.batch_size)) for job in jobs())
            else:
                del segmenter  # each worker builds its own
                results = pool.imap_unordered(_work, jobs())
            for _, n in results:
                summary["frames_segmented"] += n
                progress.update(1)
    seconds = time.perf_counter() - start
    summary["frames_cached"] = counts["cached"]
    summary["frames_recomputed"] = counts["corrupt"] + counts["stale"] + counts["forced"]
    summary["seconds"] = round(seconds, 3)
    summary["frames_per_second"] = round((summary["frames_segmented"] + summary["frames_cached"]) / max(seconds, 1e-9), 1)
    summary["problems"] = problems
    return summary

