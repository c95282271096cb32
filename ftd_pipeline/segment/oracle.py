"""`oracle`: the ground-truth objects from collect, the upper bound for every focus metric."""

from __future__ import annotations

import numpy as np

from ftd_pipeline.segment.base import Segments


class OracleSegmenter:
    """Masks of the agent (all of it, and each of its bodies), the target, and each background object.

    The whole agent comes first when the mask filter's area bounds admit it (its parts then
    fall to the containment rule); a large agent is still found through its bodies. It
    needs the ground-truth ids of the frames, so it segments by dataset key, not pixels.
    """

    name = "oracle"
    needs_ground_truth = True

    def fingerprint(self) -> dict:
        return {"backend": self.name, "version": 2}

    def segment_ids(self, ids: np.ndarray, labels: dict) -> list[Segments]:
        kinds = np.asarray(labels["labels"])
        bodies = np.asarray(labels["body_names"])
        objects = [np.flatnonzero(kinds == "agent"), np.flatnonzero(kinds == "target")]
        relevant = np.isin(kinds, ("agent", "target"))
        objects += [np.flatnonzero(relevant & (bodies == body)) for body in dict.fromkeys(bodies[relevant])]
        objects += [[i] for i in np.flatnonzero((kinds == "floor") | (kinds == "scene"))]
        objects.append([labels["sky_id"]])
        out = []
        for frame_ids in ids:
            masks = [np.isin(frame_ids, obj) for obj in objects if len(obj)]
            masks = np.stack([m for m in masks if m.any()] or [np.zeros(frame_ids.shape, bool)])
            masks = masks[masks.reshape(len(masks), -1).any(axis=1)]
            ones = np.ones(len(masks), dtype=np.float32)
            out.append(Segments(masks, ones, ones))
        return out

    def segment(self, frames: np.ndarray) -> list[Segments]:
        raise TypeError("the oracle segments dataset frames by their ground truth; use segment_ids")
