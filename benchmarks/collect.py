"""Collect benchmark: this project's renderer and compositing against the reference approach.

Reference: MuJoCo's stock render settings through `physics.render` (as dm_control and
FTD's code call it), plus a per-pixel Python loop that pastes background pixels (FTD's
public code composites that way). All variants roll out the same episodes with the same
actions, so they render identical scenes. Prints the ratios and writes RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

from ftd_pipeline.envs.render import ensure_backend  # noqa: E402

ensure_backend()

from ftd_pipeline.data.collect import CollectConfig, RandomPolicy, collect, make_env  # noqa: E402
from ftd_pipeline.envs.distracted import episode_seed, object_ids  # noqa: E402


def per_pixel_composite(clean, ids, background, replaced_ids):
    out = clean.copy()
    height, width = ids.shape
    for y in range(height):
        for x in range(width):
            if ids[y, x] in replaced_ids:
                out[y, x] = background[y, x]
    return out


def run_variant(config, episodes, steps, variant):
    """Frames/s of rolling out `episodes` with one way of rendering, and the clean renders."""
    env = make_env(config)
    physics = env.env.physics
    policy = RandomPolicy(env.action_low, env.action_high)
    replaced_ids = {-1, *env.labels.floor_ids}
    frames, clean = 0, []
    start = time.perf_counter()
    for episode in episodes:
        rng = np.random.default_rng([episode_seed(env.seed, episode), 1])
        if variant == "ours":
            env.reset(episode)
        else:
            env.env.task._random = np.random.RandomState(episode_seed(env.seed, episode))
            env.env.reset()
            clip = env.backgrounds.clip(env.episode_clip(episode), (84, 84))
        for t in range(steps):
            action = policy(None, rng)
            if variant == "ours":
                rendered = env.step(action).clean
            else:
                for _ in range(env.spec.action_repeat):
                    env.env.step(action)
                rendered = physics.render(84, 84, camera_id=0)
                if variant == "reference":
                    ids = object_ids(physics.render(84, 84, camera_id=0, segmentation=True))
                    per_pixel_composite(rendered, ids, clip.frame(t + 1), replaced_ids)
            clean.append(rendered)
            frames += 1
    return frames / (time.perf_counter() - start), np.stack(clean)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="walker_walk")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args()
    episodes = list(range(args.episodes))
    tuned = CollectConfig(task=args.task, out=Path("unused"), steps=args.steps, quiet=True)
    stock = CollectConfig(task=args.task, out=Path("unused"), steps=args.steps, stock_render=True, quiet=True)

    reference_fps, stock_frames = run_variant(stock, episodes, args.steps, "reference")
    stock_fps, _ = run_variant(stock, episodes, args.steps, "stock")
    ours_fps, ours_frames = run_variant(tuned, episodes, args.steps, "ours")
    pixel_diff = np.abs(ours_frames.astype(int) - stock_frames).mean(axis=(1, 2, 3))

    end_to_end = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            config = CollectConfig(task=args.task, out=Path(tmp) / f"w{workers}", episodes=args.episodes,
                                   steps=args.steps, workers=workers, quiet=True)
            summary = collect(config)
            end_to_end[workers] = summary["frames"] / summary["seconds"]

    frames = args.episodes * args.steps
    rows = [
        ("reference: stock render + segmentation render + per-pixel composite loop", reference_fps),
        ("stock render alone (no compositing)", stock_fps),
        ("this project: tuned render + segmentation + vectorised composite", ours_fps),
        ("`ftd collect --workers 1` end to end (incl. LeRobot PNG writing, ground truth)", end_to_end[1]),
        ("`ftd collect --workers 2` end to end", end_to_end[2]),
    ]
    table = "| path | frames/s |\n|---|---|\n" + "\n".join(f"| {name} | {fps:.1f} |" for name, fps in rows)
    body = (
        f"{args.task}, {args.episodes} episodes x {args.steps} agent steps ({frames} frames of 84x84), "
        f"same actions in every variant; `python benchmarks/collect.py`.\n\n{table}\n\n"
        f"- this project vs reference: **{ours_fps / reference_fps:.1f}x**\n"
        f"- this project vs stock rendering alone: **{ours_fps / stock_fps:.1f}x** (target >= 3x)\n"
        f"- end to end, 2 workers vs 1: {end_to_end[2] / end_to_end[1]:.2f}x\n"
        f"- tuned vs stock render of the same states, mean absolute pixel difference over all {frames} frames: "
        f"{pixel_diff.mean():.3f} / 255 (worst frame {pixel_diff.max():.3f} / 255)\n"
    )
    print(body)
    if not args.no_write:
        write_section(f"collect ({args.task})", body)


if __name__ == "__main__":
    main()
