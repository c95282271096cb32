"""The mask filter, rule by rule (DESIGN.md: area, clip window, containment, sort, k, padding, fallback)."""

import numpy as np
import pytest

from ftd_pipeline.envs.tasks import get_task
from ftd_pipeline.segment.base import Segments
from ftd_pipeline.segment.mask_filter import MaskFilter


def box(y0, y1, x0, x1, shape=(84, 84)):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def segs(*masks):
    ones = np.ones(len(masks), np.float32)
    return Segments(np.stack(masks), ones, ones)


WIDE = MaskFilter(min_area=1, max_area=10_000, k=9)


def test_sorted_by_area_largest_first():
    small, large, medium = box(0, 5, 0, 5), box(20, 40, 20, 40), box(60, 70, 60, 70)
    out = WIDE(segs(small, large, medium))
    assert out.source[:3].tolist() == [1, 2, 0]
    assert out.masks[0].sum() == 400 and out.masks[1].sum() == 100 and out.masks[2].sum() == 25


def test_area_bounds_are_inclusive():
    f = MaskFilter(min_area=100, max_area=300)
    out = f(segs(box(0, 10, 0, 10), box(20, 29, 20, 29), box(40, 60, 40, 60), box(60, 75, 60, 80)))
    # 100 (kept, bound), 81 (too small), 400 (too large), 300 (kept, bound)
    assert sorted(out.source[out.valid].tolist()) == [0, 3]


def test_clip_window_drops_masks_with_no_pixel_inside():
    f = MaskFilter(min_area=1, max_area=10_000, clip_window=(20, 64))
    outside = box(0, 15, 0, 15)  # entirely in the top-left margin
    touching = box(10, 21, 10, 21)  # one row and column inside
    out = f(segs(outside, touching))
    assert out.source[out.valid].tolist() == [1]


def test_containment_drops_masks_mostly_inside_a_kept_one():
    big = box(10, 50, 10, 50)
    inside = box(20, 30, 20, 30)  # 100% inside
    mostly = box(45, 55, 20, 30)  # 50% inside
    almost = np.zeros((84, 84), bool)
    almost[49:70, 20:25] = True  # 105 px, 5 of them (4.8%) inside `big`: kept
    f = MaskFilter(min_area=1, max_area=10_000)
    out = f(segs(big, inside, mostly, almost))
    assert sorted(out.source[out.valid].tolist()) == [0, 2, 3]


def test_containment_threshold_is_95_percent():
    kept = box(0, 60, 0, 40)
    f = MaskFilter(min_area=1, max_area=10_000)
    for inside_px, expect_kept in ((96, False), (94, True)):
        m = np.zeros((84, 84), bool)
        m.flat[np.ravel_multi_index((np.arange(inside_px) % 60, np.arange(inside_px) // 60 + 5), (84, 84))] = True
        m.flat[np.ravel_multi_index((np.arange(100 - inside_px), np.full(100 - inside_px, 80)), (84, 84))] = True
        assert m.sum() == 100 and (m & kept).sum() == inside_px
        out = f(segs(kept, m))
        assert (1 in out.source[out.valid]) == expect_kept


@pytest.mark.parametrize("k", [1, 3, 9, 12])
def test_any_k_with_empty_padding(k):
    masks = [box(i * 8, i * 8 + 6, 0, 20) for i in range(5)]  # 5 disjoint masks of 120 px
    out = MaskFilter(min_area=1, max_area=10_000, k=k)(segs(*masks))
    assert out.masks.shape == (k, 84, 84) and out.valid.shape == (k,)
    assert out.valid.sum() == min(k, 5)
    assert not out.masks[~out.valid].any() and (out.source[~out.valid] == -1).all()


def test_fallback_is_the_whole_frame():
    out = MaskFilter(min_area=100, max_area=300)(segs(box(0, 2, 0, 2)))
    assert out.valid.tolist() == [True] + [False] * 8
    assert out.masks[0].all() and out.source[0] == -1
    empty = Segments(np.zeros((0, 84, 84), bool), np.zeros(0), np.zeros(0))
    assert MaskFilter()(empty, (84, 84)).masks[0].all()


def test_task_defaults_and_overrides():
    finger = MaskFilter.for_task(get_task("finger_spin"))
    assert (finger.min_area, finger.max_area, finger.clip_window) == (100, 300, (20, 64))
    walker = MaskFilter.for_task(get_task("walker_walk"), k=5, min_area=None)
    assert (walker.max_area, walker.k, walker.min_area) == (2000, 5, 100)
