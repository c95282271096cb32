"""The segment cache: `segments.zarr` in the dataset root.

    segments.zarr/<fingerprint id>/          attrs: the segmenter's full fingerprint
        episode_000007/                      attrs: frames, checksums, source files
            offsets (T+1,) int64             masks of frame t are rows offsets[t]:offsets[t+1]
            masks (M, ceil(H*W/8)) uint8     every mask the segmenter returned, bit-packed
            scores, stability (M,) float32
            areas (M,) int32
            frame_hash (T, 16) uint8         blake2b of the frame's pixels

One chunk per array per episode keeps the file count at about a dozen per episode. An
episode is written to a staging group by the worker that owns it and renamed into place,
so a reader never sees half of one. The group's attributes hold a CRC of every file, so a
damaged chunk is found without decoding the arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ftd_pipeline.segment.base import MAX_MASKS, Segments, fingerprint_id

STORE = "segments.zarr"
_ARRAYS = ("offsets", "masks", "scores", "stability", "areas", "frame_hash")


class CacheCorrupt(Exception):
    """A cached episode failed verification; the message says what."""


def frame_hashes(frames: np.ndarray) -> np.ndarray:
    """(T, 16) uint8: a hash of each frame's pixels."""
    return np.stack([np.frombuffer(hashlib.blake2b(f.tobytes(), digest_size=16).digest(), np.uint8) for f in frames])


def _episode_name(episode: int) -> str:
    return f"episode_{episode:06d}"


def _crc(path: Path) -> int:
    return zlib.crc32(path.read_bytes())


def _checksums(group_dir: Path) -> dict[str, int]:
    """CRC of every file of an episode group except its own zarr.json (which holds them)."""
    return {
        str(p.relative_to(group_dir)): _crc(p)
        for p in sorted(group_dir.rglob("*"))
        if p.is_file() and p != group_dir / "zarr.json"
    }


@dataclass
class CachedEpisode:
    offsets: np.ndarray
    masks: np.ndarray  # packed
    scores: np.ndarray
    stability: np.ndarray
    areas: np.ndarray
    frame_hash: np.ndarray
    shape: tuple[int, int]
    source: dict

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def segments(self, t: int) -> Segments:
        lo, hi = self.offsets[t], self.offsets[t + 1]
        h, w = self.shape
        masks = np.unpackbits(self.masks[lo:hi], axis=1, count=h * w).reshape(hi - lo, h, w).astype(bool)
        return Segments(masks, self.scores[lo:hi], self.stability[lo:hi])


class SegmentCache:
    """The cache of one segmenter (one fingerprint) in one dataset."""

    def __init__(self, root: Path, fingerprint: dict):
        self.root = Path(root)
        self.fingerprint = fingerprint
        self.id = fingerprint_id(fingerprint)
        self.path = self.root / STORE / self.id

    def ensure(self) -> None:
        """Create the store and this segmenter's group (once, before workers write into it)."""
        store = self.root / STORE
        if not (store / "zarr.json").is_file():
            zarr.open_group(store, mode="w")
        if not (self.path / "zarr.json").is_file():
            zarr.open_group(self.path, mode="w", attributes={"fingerprint": self.fingerprint})
        for leftover in self.path.glob(".staging_*"):  # from a killed run
            shutil.rmtree(leftover, ignore_errors=True)

    def episodes(self) -> list[int]:
        if not self.path.is_dir():
            return []
        return sorted(int(p.name.split("_")[1]) for p in self.path.glob("episode_*") if p.is_dir())

    def write_episode(
        self, episode: int, segments: list[Segments], hashes: np.ndarray, shape: tuple[int, int], source: dict
    ) -> None:
        segments = [s.largest(MAX_MASKS) for s in segments]
        counts = np.array([len(s) for s in segments], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        nbytes = (shape[0] * shape[1] + 7) // 8
        packed = [np.packbits(s.masks.reshape(len(s), -1), axis=1) for s in segments if len(s)]
        arrays = {
            "offsets": offsets,
            "masks": np.concatenate(packed) if packed else np.zeros((0, nbytes), np.uint8),
            "scores": np.concatenate([s.scores for s in segments]).astype(np.float32),
            "stability": np.concatenate([s.stability for s in segments]).astype(np.float32),
            "areas": np.concatenate([s.areas for s in segments]).astype(np.int32),
            "frame_hash": np.asarray(hashes, dtype=np.uint8),
        }
        staging = self.path / f".staging_{_episode_name(episode)}_{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)
        group = zarr.open_group(staging, mode="w")
        for name, data in arrays.items():
            group.create_array(name, data=data, chunks=tuple(max(1, n) for n in data.shape))
        group.attrs.update(
            {"frames": len(segments), "shape": list(shape), "source": source, "checksums": _checksums(staging)}
        )
        final = self.path / _episode_name(episode)
        if final.exists():  # replacing a stale or corrupt episode: move it aside first
            old = self.path / f".staging_old_{_episode_name(episode)}_{os.getpid()}"
            final.rename(old)
            staging.rename(final)
            shutil.rmtree(old)
        else:
            staging.rename(final)

    def verify(self, episode: int) -> dict:
        """Check every file of a cached episode against its checksum; returns its attributes."""
        group_dir = self.path / _episode_name(episode)
        try:
            attrs = json.loads((group_dir / "zarr.json").read_text())["attributes"]
            expected = attrs["checksums"]
        except (OSError, ValueError, KeyError) as exc:
            raise CacheCorrupt(f"{group_dir.name}: unreadable group metadata ({exc.__class__.__name__})") from None
        actual = _checksums(group_dir)
        for name, crc in expected.items():
            if actual.get(name) != crc:
                raise CacheCorrupt(f"{group_dir.name}/{name}: checksum mismatch")
        return attrs

    def read_episode(self, episode: int) -> CachedEpisode:
        attrs = self.verify(episode)
        group = zarr.open_group(self.path / _episode_name(episode), mode="r")
        try:
            data = {name: group[name][:] for name in _ARRAYS}
        except Exception as exc:  # a damaged chunk that got past the checksums
            raise CacheCorrupt(f"{_episode_name(episode)}: {exc}") from None
        return CachedEpisode(**data, shape=tuple(attrs["shape"]), source=attrs["source"])


def list_caches(root: Path) -> list[tuple[str, dict]]:
    """(id, fingerprint) of every segmenter cached in a dataset."""
    store = Path(root) / STORE
    out = []
    for path in sorted(store.iterdir()) if store.is_dir() else []:
        meta = path / "zarr.json"
        if path.is_dir() and meta.is_file():
            out.append((path.name, json.loads(meta.read_text())["attributes"].get("fingerprint", {})))
    return out
