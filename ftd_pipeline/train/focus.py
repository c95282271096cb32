"""Focus metrics (DESIGN.md, Table 2), measured against the ground truth of collect.

- purity of a segment: the fraction of its pixels that belong to the agent;
- segmenter success: some filtered segment has purity >= 0.5, and those agent segments
  cover at least half of the agent's pixels (coverage);
- selector success: where the segmenter succeeded, the highest-attention segment has
  purity >= 0.5; overall = segmenter success x selector success. Attention-weighted purity
  sum_i A_i * purity_i is reported too, and uniform attention gives the floor.
"""

from __future__ import annotations

import numpy as np

PURE = 0.5


def purity(masks: np.ndarray, valid: np.ndarray, agent: np.ndarray) -> np.ndarray:
    """(..., k) purity of each segment; 0 for empty or invalid slots. masks (..., k, H, W)."""
    area = masks.sum(axis=(-2, -1))
    inside = (masks & agent[..., None, :, :]).sum(axis=(-2, -1))
    return np.where(valid & (area > 0), inside / np.maximum(area, 1), 0.0)


def segmenter_focus(masks: np.ndarray, valid: np.ndarray, agent: np.ndarray) -> dict:
    """Per-frame metrics for a batch: masks (T, k, H, W), valid (T, k), agent (T, H, W)."""
    p = purity(masks, valid, agent)
    agent_segments = p >= PURE
    covered = (masks & agent_segments[..., None, None]).any(axis=1) & agent
    coverage = covered.sum(axis=(-2, -1)) / np.maximum(agent.sum(axis=(-2, -1)), 1)
    success = agent_segments.any(axis=1) & (coverage >= 0.5)
    return {"purity": p, "coverage": coverage, "success": success, "best_purity": p.max(axis=1)}


def selector_focus(attention: np.ndarray, purities: np.ndarray, valid: np.ndarray, segmenter_success: np.ndarray) -> dict:
    """attention, purities, valid: (T, k); returns selector metrics and the uniform-attention floor."""
    top = np.take_along_axis(purities, attention.argmax(axis=1)[:, None], axis=1)[:, 0]
    uniform = valid / np.maximum(valid.sum(axis=1, keepdims=True), 1)
    ok = segmenter_success.astype(bool)

    def rate(x):
        return float(x[ok].mean()) if ok.any() else float("nan")

    return {
        "selector_success": rate(top >= PURE),
        "overall_success": float(ok.mean() * rate(top >= PURE)) if ok.any() else 0.0,
        "attention_weighted_purity": float((attention * purities).sum(axis=1).mean()),
        "uniform_weighted_purity": float((uniform * purities).sum(axis=1).mean()),
        # A uniform selector picks a random valid segment: its expected top-segment success.
        "uniform_selector_success": rate((uniform * (purities >= PURE)).sum(axis=1)),
    }


def summarise(per_frame: list[dict]) -> dict:
    """Means over frames in which the agent is visible."""
    success = np.concatenate([f["success"] for f in per_frame])
    coverage = np.concatenate([f["coverage"] for f in per_frame])
    best = np.concatenate([f["best_purity"] for f in per_frame])
    return {
        "frames": int(len(success)),
        "segmenter_success": float(success.mean()) if len(success) else float("nan"),
        "coverage": float(coverage.mean()) if len(success) else float("nan"),
        "best_purity": float(best.mean()) if len(success) else float("nan"),
    }
