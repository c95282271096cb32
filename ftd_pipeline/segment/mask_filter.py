"""The FTD mask filter (DESIGN.md), applied when segments are read, so it can change freely.

In order: sort by area, largest first; keep areas in [min_area, max_area]; drop masks with
no pixel inside the clip window; drop a mask when more than `containment` of it lies
inside an already kept mask; keep the first k; pad with empty masks. If none survive,
slot 0 is the whole frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ftd_pipeline.segment.base import Segments


@dataclass(frozen=True)
class MaskFilter:
    min_area: int = 100
    max_area: int = 300
    clip_window: tuple[int, int] = (0, 84)  # [lo, hi) in pixels, on both axes
    containment: float = 0.95
    k: int = 9

    @classmethod
    def for_task(cls, spec, **overrides) -> "MaskFilter":
        """The task registry's defaults, with any non-None override."""
        base = dict(min_area=spec.min_area, max_area=spec.max_area, clip_window=tuple(spec.clip_window))
        base.update({key: value for key, value in overrides.items() if value is not None})
        base["clip_window"] = tuple(base["clip_window"])
        return cls(**base)

    def to_dict(self) -> dict:
        return asdict(self)

    def __call__(self, segments: Segments, shape: tuple[int, int] | None = None) -> "Filtered":
        height, width = shape or segments.masks.shape[1:]
        masks = segments.masks
        areas = segments.areas
        lo, hi = self.clip_window
        in_window = masks[:, lo:hi, lo:hi].reshape(len(masks), -1).any(axis=1) if len(masks) else np.zeros(0, bool)
        out = np.zeros((self.k, height, width), dtype=bool)
        source = np.full(self.k, -1, dtype=np.int64)
        kept = 0
        for i in np.argsort(-areas, kind="stable"):
            if kept == self.k:
                break
            if not (self.min_area <= areas[i] <= self.max_area) or not in_window[i]:
                continue
            # Overlap with each kept mask at once; drop a mask that is mostly inside one of them.
            overlap = (out[:kept] & masks[i]).reshape(kept, height * width).sum(axis=1)
            if kept and (overlap > self.containment * areas[i]).any():
                continue
            out[kept] = masks[i]
            source[kept] = i
            kept += 1
        valid = np.zeros(self.k, dtype=bool)
        valid[:kept] = True
        if kept == 0 and self.k > 0:
            out[0] = True  # FTD's fallback: the whole frame
            valid[0] = True
        return Filtered(out, valid, source)


@dataclass
class Filtered:
    masks: np.ndarray  # (k, H, W) bool; empty where not valid
    valid: np.ndarray  # (k,) bool
    source: np.ndarray  # (k,) index into the segmenter's masks; -1 for padding and the fallback
