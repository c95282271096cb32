"""What every segmenter returns, and the protocol the backends implement."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Protocol

import numpy as np

# The cache keeps at most this many masks per frame (largest first); the mask filter
# keeps k=9 of them, so the cap only matters for segmenters that over-segment.
MAX_MASKS = 128


@dataclass
class Segments:
    """Every mask a segmenter found in one frame, before the mask filter."""

    masks: np.ndarray  # (N, H, W) bool
    scores: np.ndarray  # (N,) float32: predicted IoU (SAM) or 1.0
    stability: np.ndarray  # (N,) float32: stability score (SAM) or 1.0

    def __post_init__(self):
        self.masks = np.asarray(self.masks, dtype=bool)
        n = len(self.masks)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(n)
        self.stability = np.asarray(self.stability, dtype=np.float32).reshape(n)

    @property
    def areas(self) -> np.ndarray:
        return self.masks.sum(axis=(1, 2))

    def __len__(self) -> int:
        return len(self.masks)

    def largest(self, cap: int = MAX_MASKS) -> "Segments":
        """At most `cap` masks, sorted by area, largest first (stable for ties)."""
        order = np.argsort(-self.areas, kind="stable")[:cap]
        return Segments(self.masks[order], self.scores[order], self.stability[order])


class Segmenter(Protocol):
    name: str

    def fingerprint(self) -> dict:
        """Everything that decides the output: backend, parameters, weights hash."""
        ...

    def segment(self, frames: np.ndarray) -> list[Segments]:
        """frames: (B, H, W, 3) uint8 RGB -> one Segments per frame."""
        ...


def fingerprint_id(fingerprint: dict) -> str:
    """Short stable name of a fingerprint, used as the cache group name."""
    blob = json.dumps(fingerprint, sort_keys=True, default=str).encode()
    return f"{fingerprint.get('backend', 'segmenter')}-{hashlib.sha256(blob).hexdigest()[:12]}"


def file_sha256(path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()
