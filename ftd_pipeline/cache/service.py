"""The segmentation service training uses: filtered masks from the cache, or computed live.

Frames that come with a dataset key (episode, frame index) and whose pixels still hash to
what the cache holds are served from it; all others are segmented live in batches. Live
results for keyed frames are written back by `flush()`, one whole episode at a time.
"""

from __future__ import annotations

import numpy as np

from ftd_pipeline.cache.store import CacheCorrupt, SegmentCache, frame_hashes
from ftd_pipeline.segment.mask_filter import MaskFilter
from ftd_pipeline.segment.stage import segment_frames


class SegmentationService:
    def __init__(self, root, segmenter, mask_filter: MaskFilter, batch_size: int = 32, write_back: bool = True):
        self.segmenter = segmenter
        self.mask_filter = mask_filter
        self.batch_size = batch_size
        self.write_back = write_back
        self.cache = SegmentCache(root, segmenter.fingerprint())
        self._episodes: dict[int, object] = {}  # episode -> CachedEpisode, or None if not cached
        self._pending: dict[int, dict[int, tuple]] = {}  # episode -> frame -> (segments, hash)
        self.hits = 0
        self.misses = 0

    @property
    def hit_rate(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 0.0

    def _cached(self, episode: int):
        if episode not in self._episodes:
            try:
                self._episodes[episode] = self.cache.read_episode(episode) if episode in self.cache.episodes() else None
            except CacheCorrupt:
                self._episodes[episode] = None  # served live; `ftd segment` repairs the cache
        return self._episodes[episode]

    def segments(self, frames: np.ndarray, keys=None, ids=None, labels=None) -> list:
        """Unfiltered segments of each frame (B, H, W, 3)."""
        hashes = frame_hashes(frames)
        out = [None] * len(frames)
        for b, key in enumerate(keys or []):
            if key is None:
                continue
            episode, t = map(int, key)
            cached = self._cached(episode)
            if cached is not None and t < len(cached) and np.array_equal(cached.frame_hash[t], hashes[b]):
                out[b] = cached.segments(t)
        missing = [b for b in range(len(frames)) if out[b] is None]
        self.hits += len(frames) - len(missing)
        self.misses += len(missing)
        if missing:
            fresh = segment_frames(self.segmenter, frames[missing], None if ids is None else ids[missing], labels,
                                   self.batch_size)
            for b, seg in zip(missing, fresh):
                out[b] = seg
                if keys and keys[b] is not None and self.write_back:
                    episode, t = map(int, keys[b])
                    self._pending.setdefault(episode, {})[t] = (seg, hashes[b])
        return out

    def filtered(self, frames: np.ndarray, keys=None, ids=None, labels=None) -> tuple[np.ndarray, np.ndarray]:
        """(B, k, H, W) bool masks and (B, k) valid slots, after the mask filter."""
        results = [self.mask_filter(s, frames.shape[1:3]) for s in self.segments(frames, keys, ids, labels)]
        return np.stack([r.masks for r in results]), np.stack([r.valid for r in results])

    def flush(self) -> int:
        """Write live results of keyed frames into the cache; returns episodes written.

        Each episode is written up to its first unknown frame (frames 0..n-1 cached or live);
        frames after a gap stay pending until the gap is filled.
        """
        if self._pending:
            self.cache.ensure()
        written = 0
        for episode, fresh in list(self._pending.items()):
            cached = self._cached(episode)
            known = len(cached) if cached is not None else 0
            segments, hashes = [], []
            for t in range(max(known, max(fresh) + 1)):
                if t in fresh:
                    segments.append(fresh[t][0])
                    hashes.append(fresh[t][1])
                elif t < known:
                    segments.append(cached.segments(t))
                    hashes.append(cached.frame_hash[t])
                else:
                    break
            if not any(t in fresh for t in range(len(segments))):
                continue  # nothing new before the first gap
            source = cached.source if cached is not None else {"live": True, "files": []}
            self.cache.write_episode(episode, segments, np.stack(hashes), segments[0].masks.shape[1:], source)
            self._episodes.pop(episode, None)
            remaining = {t: v for t, v in fresh.items() if t >= len(segments)}
            if remaining:
                self._pending[episode] = remaining
            else:
                del self._pending[episode]
            written += 1
        return written
