"""MobileSAM speed levers against the reference "segment everything" run, on the same frames.

Reference: `mobile_sam.SamAutomaticMaskGenerator` with the FTD paper's settings (image size
1024, points_per_side 8, pred_iou_thresh 0.5, stability_score_thresh 0.5, box_nms_thresh 0.7),
one frame at a time. Each lever changes one thing through `MobileSamSegmenter`.

    python benchmarks/_mobilesam_levers.py                # random weights (no download here)
    python benchmarks/_mobilesam_levers.py --checkpoint weights/mobile_sam.pt --frames 8

With random weights the timings hold (the compute does not depend on the values) but the IoU
column only says how much a lever moves the masks of a hand-structured random decoder; rerun
with the real weights for the quality trade-off.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ftd_pipeline.segment.base import Segments
from ftd_pipeline.segment.mobilesam import (
    MobileSamSegmenter,
    SamAutomaticMaskGenerator,
    _to_segments,
    check_device,
    load_mobilesam,
    make_random_checkpoint,
)

PAPER = dict(points_per_side=8, pred_iou_thresh=0.5, stability_score_thresh=0.5, box_nms_thresh=0.7)


def mask_iou_vs_reference(reference: list[Segments], lever: list[Segments]) -> float | None:
    """Mean over frames of the mean, over the reference's masks, of each one's best IoU with a lever mask.

    A reference mask the lever has nothing like scores 0 (so does every reference mask when the
    lever keeps no mask in that frame). Extra lever masks are not penalised. Frames where the
    reference kept no mask are left out; None when that is every frame.
    """
    per_frame = []
    for ref, lev in zip(reference, lever):
        if len(ref) == 0:
            continue
        if len(lev) == 0:
            per_frame.append(0.0)
            continue
        a = ref.masks.reshape(len(ref), -1).astype(np.float32)
        b = lev.masks.reshape(len(lev), -1).astype(np.float32)
        inter = a @ b.T
        union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
        per_frame.append(float((inter / np.maximum(union, 1)).max(axis=1).mean()))
    return float(np.mean(per_frame)) if per_frame else None


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return out, time.perf_counter() - start


def run_levers(frames: np.ndarray, checkpoint: Path, device: str = "cpu") -> list[dict]:
    """One row per lever: lever, seconds_per_frame, speedup_vs_reference, mean_mask_iou_vs_reference.

    Also masks_per_frame. Model loading is not timed; a short untimed warm-up runs first.
    half is only tried on a CUDA device. On 2 CPU cores a frame costs the reference ~8 s.
    """
    frames = np.asarray(frames)
    n = len(frames)
    model = load_mobilesam(checkpoint, device)
    generator = SamAutomaticMaskGenerator(model, **PAPER)
    MobileSamSegmenter(checkpoint, device, image_size=256).segment(frames[:1])  # warm-up
    with torch.inference_mode():
        reference, seconds = _timed(lambda: [_to_segments(generator.generate(f), f.shape[:2]) for f in frames])
    del model, generator
    rows = [dict(lever="reference (1024, 8x8 points, fp32, 1 frame/pass)", seconds_per_frame=seconds / n,
                 speedup_vs_reference=1.0, mean_mask_iou_vs_reference=mask_iou_vs_reference(reference, reference),
                 masks_per_frame=float(np.mean([len(s) for s in reference])))]
    levers = [("image_size=512", dict(image_size=512)), ("image_size=256", dict(image_size=256)),
              ("points_per_side=4", dict(points_per_side=4)), (f"batch_size={n} (encoder)", dict(batch_size=n))]
    if check_device(device).type == "cuda":
        levers.append(("half (fp16 autocast)", dict(half=True)))
    for name, options in levers:
        segmenter = MobileSamSegmenter(checkpoint, device, **options)
        segments, seconds = _timed(lambda: segmenter.segment(frames))
        del segmenter
        rows.append(dict(lever=name, seconds_per_frame=seconds / n,
                         speedup_vs_reference=rows[0]["seconds_per_frame"] * n / seconds,
                         mean_mask_iou_vs_reference=mask_iou_vs_reference(reference, segments),
                         masks_per_frame=float(np.mean([len(s) for s in segments]))))
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = ["| lever | s/frame | speedup | mean mask IoU vs reference | masks/frame |", "|---|---|---|---|---|"]
    for r in rows:
        iou = "n/a (reference kept no mask)" if r["mean_mask_iou_vs_reference"] is None \
            else f"{r['mean_mask_iou_vs_reference']:.3f}"
        lines.append(f"| {r['lever']} | {r['seconds_per_frame']:.2f} | {r['speedup_vs_reference']:.2f}x | {iou} "
                     f"| {r['masks_per_frame']:.1f} |")
    return "\n".join(lines)


def sample_frames(n: int) -> np.ndarray:
    """n 84x84 natural-image frames: procedural background clips, one frame each."""
    from ftd_pipeline.envs.backgrounds import ProceduralBackgrounds

    source = ProceduralBackgrounds()
    return np.stack([source.clip(i, (84, 84)).frame(10 * i) for i in range(n)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3, help="84x84 frames to segment (default 3: ~2 min on 2 cores)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--checkpoint", type=Path, help="real weights/mobile_sam.pt (default: random weights)")
    args = parser.parse_args()
    frames = sample_frames(args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint or make_random_checkpoint(Path(tmp) / "mobile_sam_random.pt")
        rows = run_levers(frames, checkpoint, args.device)
    weights = args.checkpoint or "random structured weights"
    print(f"{len(frames)} frames of 84x84, {args.device}, torch threads {torch.get_num_threads()}, weights: {weights}\n")
    print(format_rows(rows))


if __name__ == "__main__":
    main()
