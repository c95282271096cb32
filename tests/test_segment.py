"""`ftd segment`, the Zarr segment cache, the segmentation service and `ftd focus-report`."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import run_ftd

from ftd_pipeline.cache.service import SegmentationService
from ftd_pipeline.cache.store import STORE, SegmentCache
from ftd_pipeline.data import dataset as ds
from ftd_pipeline.data.collect import CollectConfig, collect
from ftd_pipeline.segment.classical import FelzenszwalbSegmenter
from ftd_pipeline.segment.report import find_cache, focus_report, task_filter
from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset


@pytest.fixture(scope="module")
def segmented_walker(walker_dataset, tmp_path_factory):
    """A segmented copy, for tests that only check it is left alone."""
    root = tmp_path_factory.mktemp("segmented") / "walker"
    shutil.copytree(walker_dataset, root)
    segment_dataset(root, SegmenterSpec(), quiet=True)
    return root


@pytest.fixture
def walker(walker_dataset, tmp_path):
    root = tmp_path / "walker"
    shutil.copytree(walker_dataset, root)
    return root


def cache_files(root):
    return sorted((str(p.relative_to(root)), p.read_bytes()) for p in (root / STORE).rglob("*") if p.is_file())


def test_oracle_segmenter_succeeds_on_every_frame(walker):
    summary = segment_dataset(walker, SegmenterSpec(backend="oracle"), quiet=True)
    assert summary["frames_segmented"] == 40
    report = focus_report(walker, "oracle")
    assert report["frames"] == 40 and report["segmenter_success"] == 1.0 and report["coverage"] == 1.0


def test_cache_round_trip_equals_live_segmentation(walker):
    segment_dataset(walker, SegmenterSpec(), quiet=True)
    cache = find_cache(walker, "felzenszwalb")
    frames = ds.episode_frames(ds.load(walker), 1)
    live = FelzenszwalbSegmenter().segment(frames[:5])
    cached = cache.read_episode(1)
    for t in range(5):
        expected = live[t].largest()
        np.testing.assert_array_equal(cached.segments(t).masks, expected.masks)
        np.testing.assert_array_equal(cached.areas[cached.offsets[t]:cached.offsets[t + 1]], expected.areas)


def test_second_run_recomputes_nothing(walker):
    first = segment_dataset(walker, SegmenterSpec(), workers=2, quiet=True)
    before = cache_files(walker)
    second = segment_dataset(walker, SegmenterSpec(), workers=2, quiet=True)
    assert first["frames_segmented"] == 40
    assert second["frames_segmented"] == 0 and second["frames_cached"] == 40 and second["frames_recomputed"] == 0
    assert cache_files(walker) == before


def test_workers_give_the_same_cache(walker, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(walker, other)
    segment_dataset(walker, SegmenterSpec(), workers=1, quiet=True)
    segment_dataset(other, SegmenterSpec(), workers=2, quiet=True)
    a, b = find_cache(walker, "felzenszwalb"), find_cache(other, "felzenszwalb")
    for e in range(2):
        x, y = a.read_episode(e), b.read_episode(e)
        np.testing.assert_array_equal(x.masks, y.masks)
        np.testing.assert_array_equal(x.frame_hash, y.frame_hash)


def test_corrupt_chunk_is_detected_and_recomputed(walker, capsys):
    segment_dataset(walker, SegmenterSpec(), quiet=True)
    cache = find_cache(walker, "felzenszwalb")
    good = cache.read_episode(1).masks.copy()
    chunk = next((cache.path / "episode_000001" / "masks" / "c").rglob("*"))
    while chunk.is_dir():
        chunk = next(chunk.iterdir())
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    summary = segment_dataset(walker, SegmenterSpec(), quiet=True)
    assert summary["frames_recomputed"] == 20 and summary["frames_segmented"] == 20
    assert any("episode_000001" in p and "checksum" in p for p in summary["problems"])
    assert "checksum mismatch" in capsys.readouterr().err
    np.testing.assert_array_equal(cache.read_episode(1).masks, good)


def test_changed_frames_are_found_by_hash_and_recomputed(walker, tmp_path):
    # Same layout, other pixels: a cache copied from another dataset is stale frame by frame.
    other = tmp_path / "other"
    collect(CollectConfig(task="walker_walk", out=other, episodes=2, steps=20, seed=11, quiet=True))
    segment_dataset(walker, SegmenterSpec(), quiet=True)
    shutil.copytree(walker / STORE, other / STORE)
    summary = segment_dataset(other, SegmenterSpec(), quiet=True)
    assert summary["frames_recomputed"] == 40 and summary["frames_cached"] == 0
    assert any("changed since they were segmented" in p for p in summary["problems"])
    again = segment_dataset(other, SegmenterSpec(), quiet=True)
    assert again["frames_segmented"] == 0 and again["frames_cached"] == 40


def test_killed_segment_run_completes_on_rerun(tmp_path):
    root = tmp_path / "walker"
    collect(CollectConfig(task="walker_walk", out=root, episodes=6, steps=40, seed=2, quiet=True))
    proc = subprocess.Popen(
        [sys.executable, "-c", "from ftd_pipeline.cli import main; main()", "segment", str(root), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            groups = list((root / STORE).glob("*/episode_*"))
            if len(groups) >= 1:
                break
            time.sleep(0.002)
        assert proc.poll() is None, "segment finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    cache = find_cache(root, "felzenszwalb")
    done = cache.episodes()
    assert 1 <= len(done) < 6
    for e in done:
        assert len(cache.read_episode(e)) == 40  # no half-written episode is visible
    result = run_ftd("segment", root, "--quiet")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["frames_cached"] == 40 * len(done) and summary["frames_segmented"] == 40 * (6 - len(done))
    assert cache.episodes() == list(range(6)) and not list(cache.path.glob(".staging_*"))


def test_service_serves_cache_and_computes_the_rest_live(walker):
    segment_dataset(walker, SegmenterSpec(), quiet=True)
    data = ds.load(walker)
    frames = ds.episode_frames(data, 0)
    service = SegmentationService(walker, FelzenszwalbSegmenter(), task_filter(walker))
    masks, valid = service.filtered(frames[:8], keys=[(0, t) for t in range(8)])
    assert service.hits == 8 and service.misses == 0 and masks.shape == (8, 9, 84, 84)
    live, live_valid = service.filtered(frames[:8])  # no keys: computed live, same answer
    np.testing.assert_array_equal(live, masks)
    assert service.hit_rate == 0.5
    # A changed frame under a known key is recomputed, not served stale.
    changed = frames[:1].copy()
    changed[0, :10] = 0
    service.filtered(changed, keys=[(0, 0)])
    assert service.misses == 9


def test_service_writes_back_live_episodes(walker):
    frames = ds.episode_frames(ds.load(walker), 1)
    service = SegmentationService(walker, FelzenszwalbSegmenter(), task_filter(walker))
    service.filtered(frames[:10], keys=[(7, t) for t in range(10)])  # an online episode, not in the dataset
    service.filtered(frames[12:14], keys=[(7, 12), (7, 13)])  # a gap at 10, 11: not written yet
    assert service.flush() == 1 and SegmentCache(walker, service.segmenter.fingerprint()).episodes() == [7]
    again = SegmentationService(walker, FelzenszwalbSegmenter(), task_filter(walker))
    again.filtered(frames[:10], keys=[(7, t) for t in range(10)])
    assert again.hits == 10
    service.filtered(frames[10:12], keys=[(7, 10), (7, 11)])
    assert service.flush() == 1 and len(again.cache.read_episode(7)) == 14


def test_segments_sheet_and_focus_report_cli(walker, tmp_path):
    assert run_ftd("segment", walker, "--quiet").returncode == 0
    result = run_ftd("focus-report", walker, "--json", tmp_path / "focus.json")
    assert result.returncode == 0, result.stderr
    assert "| walker_walk | felzenszwalb | 40 |" in result.stdout
    report = json.loads((tmp_path / "focus.json").read_text())[0]
    assert 0 <= report["segmenter_success"] <= 1 and report["filter"]["max_area"] == 2000
    k3 = run_ftd("focus-report", walker, "--k", 3, "--json", tmp_path / "k3.json")
    assert json.loads((tmp_path / "k3.json").read_text())[0]["segments_per_frame"] <= 3, k3.stderr
    result = run_ftd("show", walker, "--segments", "felzenszwalb", "--frames", 3, "--out", tmp_path / "seg.png")
    assert result.returncode == 0, result.stderr
    import cv2

    sheet = cv2.imread(str(tmp_path / "seg.png"))
    assert sheet.shape[1] > 11 * 84 * 2 and sheet.shape[0] > 3 * 84 * 2  # frame + 9 segments + truth, 3 rows


def assert_one_line_error(result, *words):
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.mark.parametrize("args,words", [
    (("--workers", "0"), ("--workers",)),
    (("--backend", "sam3"), ("unknown backend",)),
    (("--device", "cuda"), ("CUDA",)),
    (("--backend", "mobilesam"), ("--checkpoint",)),
    (("--backend", "mobilesam", "--checkpoint", "nope.pt"), ("nope.pt",)),
])
def test_bad_input_leaves_cache_untouched(segmented_walker, args, words):
    before = cache_files(segmented_walker)
    result = run_ftd("segment", segmented_walker, *args, env={"FTD_MOBILESAM_CHECKPOINT": ""})
    assert_one_line_error(result, *words)
    assert cache_files(segmented_walker) == before


def test_not_a_dataset_and_missing_cache(tmp_path, segmented_walker):
    assert_one_line_error(run_ftd("segment", tmp_path), "not an ftd dataset")
    assert not (tmp_path / STORE).exists()
    assert_one_line_error(run_ftd("focus-report", segmented_walker, "--backend", "oracle"), "ftd segment")
