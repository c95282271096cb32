"""Segment benchmark, in one run on the same frames:

1. `ftd segment --workers 2` against `--workers 1` (felzenszwalb, fresh cache each time);
2. a fully cached rerun against the first run;
3. each MobileSAM speed lever against the reference automatic mask generator, with the
   same (random: no real weights can be downloaded here) weights: speed and mask IoU;
4. `ftd focus-report` for felzenszwalb (and the oracle bound) on walker_walk, cheetah_run
   and finger_spin, on held-out test-split clips (the felzenszwalb defaults were tuned on
   train clips).
Prints the ratios and writes benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

from ftd_pipeline.cache.store import STORE  # noqa: E402
from ftd_pipeline.data import dataset as ds  # noqa: E402
from ftd_pipeline.data.collect import CollectConfig, collect  # noqa: E402
from ftd_pipeline.segment.report import focus_report, format_table  # noqa: E402
from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset  # noqa: E402


def timed_segment(root: Path, workers: int, fresh: bool) -> tuple[float, dict]:
    if fresh:
        shutil.rmtree(root / STORE, ignore_errors=True)
    start = time.perf_counter()
    summary = segment_dataset(root, SegmenterSpec(), workers=workers, quiet=True)
    return time.perf_counter() - start, summary


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--sam-frames", type=int, default=3, help="frames for the MobileSAM levers (~7 s each)")
    parser.add_argument("--focus-episodes", type=int, default=8)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    ds._lerobot_dataset_class()  # import torch and LeRobot before any timing
    sections = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "walker"
        collect(CollectConfig(task="walker_walk", out=root, episodes=args.episodes, steps=args.steps, workers=2, quiet=True))
        frames = args.episodes * args.steps
        one, _ = timed_segment(root, 1, fresh=True)
        two, _ = timed_segment(root, 2, fresh=True)
        rerun, summary = timed_segment(root, 2, fresh=False)
        assert summary["frames_segmented"] == 0 and summary["frames_cached"] == frames
        sections.append(
            f"walker_walk, {args.episodes} episodes x {args.steps} frames = {frames} frames, felzenszwalb; "
            f"times include reading frames through LeRobot, hashing and writing the cache.\n\n"
            f"| run | seconds | frames/s |\n|---|---|---|\n"
            f"| `--workers 1`, empty cache | {one:.2f} | {frames / one:.0f} |\n"
            f"| `--workers 2`, empty cache | {two:.2f} | {frames / two:.0f} |\n"
            f"| `--workers 2`, fully cached rerun | {rerun:.3f} | {frames / rerun:.0f} |\n\n"
            f"- workers 2 vs 1: **{one / two:.2f}x** (target >= 1.7x on 2 cores)\n"
            f"- cached rerun vs first run (`--workers 1`): **{one / rerun:.0f}x** (target >= 50x)\n"
        )

        try:
            from _mobilesam_levers import format_rows, run_levers
            from ftd_pipeline.segment.mobilesam import make_random_checkpoint
        except ImportError as exc:
            sections.append(f"MobileSAM levers not run: {exc}\n")
        else:
            checkpoint = make_random_checkpoint(Path(tmp) / "random_mobile_sam.pt")
            sam_frames = ds.episode_frames(ds.load(root), 0)[:: max(1, args.steps // args.sam_frames)][: args.sam_frames]
            rows = run_levers(sam_frames, checkpoint)
            sections.append(
                f"MobileSAM (vit_t, random weights in the real state-dict layout), {len(sam_frames)} walker frames, "
                f"2 CPU cores; each lever against the reference `SamAutomaticMaskGenerator` (points_per_side 8, "
                f"pred_iou 0.5, stability 0.5, box NMS 0.7) in the same run:\n\n{format_rows(rows)}\n"
            )

        reports = []
        for task in ("walker_walk", "cheetah_run", "finger_spin"):
            task_root = Path(tmp) / task
            collect(CollectConfig(task=task, out=task_root, episodes=args.focus_episodes, steps=50, seed=1,
                                  split="test", workers=2, quiet=True))
            for backend in ("felzenszwalb", "oracle"):
                segment_dataset(task_root, SegmenterSpec(backend=backend), workers=2, quiet=True)
                reports.append(focus_report(task_root, backend))
        sections.append(
            f"`ftd focus-report`, {args.focus_episodes} random-policy episodes x 50 frames per task, test-split "
            f"procedural clips (80-99), seed 1, the tasks' default mask filters:\n\n{format_table(reports)}\n"
        )
    body = "\n".join(sections)
    print(body)
    if not args.no_write:
        write_section("segment", body)


if __name__ == "__main__":
    main()
