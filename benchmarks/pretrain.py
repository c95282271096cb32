"""Pretrain benchmark: the faithful token CNN against the pooled one, in one run.

For each token encoder: the update time (forward, backward, Adam) at batch 128 and 32, and
the selector's focus metrics on held-out episodes after the same number of steps on the same
felzenszwalb-segmented walker_walk data. With `--evidence DIR`, also summarises the learning runs
of benchmarks/pretrain_evidence.sh (their metrics.json) into RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

from ftd_pipeline.data.collect import CollectConfig, collect  # noqa: E402
from ftd_pipeline.data.offline import build_store  # noqa: E402
from ftd_pipeline.models.ftd import FTDModel, ModelConfig  # noqa: E402
from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset  # noqa: E402
from ftd_pipeline.train.pretrain import PretrainConfig, pretrain  # noqa: E402


def update_seconds(store, token_encoder: str, batch_size: int, repeats: int = 3) -> float:
    torch.manual_seed(0)
    model = FTDModel(ModelConfig(action_dim=store.actions.shape[1], token_encoder=token_encoder))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    rng = np.random.default_rng(0)
    transitions = store.transitions()
    times = []
    for i in range(repeats + 1):  # the first step warms up
        batch = store.batch(rng.choice(transitions, batch_size))
        start = time.perf_counter()
        losses = model.losses(batch)
        optimizer.zero_grad()
        (losses["reward"] + losses["dynamic"]).backward()
        optimizer.step()
        times.append(time.perf_counter() - start)
    return float(np.mean(times[1:]))


def evidence_section(folder: Path) -> str:
    rows, ratios = [], []
    for path in sorted(folder.glob("selector_*/metrics.json")):
        m = json.loads(path.read_text())
        f = m["validation_focus"]
        ratios.append(f"- {m['backend']}: attention-weighted purity {f['attention_weighted_purity'] / f['uniform_weighted_purity']:.2f}x "
                      f"its uniform floor, selector success {f['selector_success'] / f['uniform_selector_success']:.2f}x its floor")
        rows.append(
            f"| {m['backend']} | {m['steps']} | {m['batch_size']} | {m['token_encoder']} | {m['wall_seconds_this_run'] / 60:.1f} | "
            f"{f['attention_weighted_purity']:.3f} | {f['uniform_weighted_purity']:.3f} | {f['selector_success']:.3f} | "
            f"{f['uniform_selector_success']:.3f} | {f['segmenter_success']:.3f} |"
        )
        dataset = m["dataset"]
    if not rows:
        return ""
    return (
        f"Learning evidence (`bash benchmarks/pretrain_evidence.sh`): walker_walk, random policy, procedural train "
        f"clips, {dataset['episodes']} episodes ({dataset['frames']} frames; {dataset['train_episodes']} train, "
        f"{dataset['val_episodes']} held-out episodes), `--preset cpu`; metrics on the held-out episodes against "
        f"ground truth; wall time of the training on this 2-core machine.\n\n"
        f"| segmenter | steps | batch | tokens | minutes | attention-weighted purity | uniform floor | selector success "
        f"| uniform floor | segmenter success |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        + "\n".join(ratios) + "\n"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=100, help="training steps per encoder for the focus comparison")
    parser.add_argument("--evidence", type=Path, help="folder of pretrain_evidence.sh runs to summarise")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    sections = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "walker"
        collect(CollectConfig(task="walker_walk", out=root, episodes=5, steps=100, workers=2, quiet=True))
        segment_dataset(root, SegmenterSpec(), quiet=True)
        store = build_store(root, "felzenszwalb", quiet=True)
        rows = []
        for encoder in ("faithful", "pooled"):
            t128, t32 = update_seconds(store, encoder, 128), update_seconds(store, encoder, 32)
            config = PretrainConfig(root=str(root), out=str(Path(tmp) / f"{encoder}.pt"), steps=args.steps,
                                    backend="felzenszwalb", batch_size=32, token_encoder=encoder, eval_every=args.steps,
                                    quiet=True)
            start = time.perf_counter()
            focus = pretrain(config)["validation_focus"]
            rows.append((encoder, t128, t32, time.perf_counter() - start, focus))
    table = "\n".join(
        f"| {e} | {a:.2f} | {b:.2f} | {w:.0f} | {f['attention_weighted_purity']:.3f} | {f['uniform_weighted_purity']:.3f} | "
        f"{f['selector_success']:.3f} |" for e, a, b, w, f in rows
    )
    speedup = rows[0][1] / rows[1][1]
    sections.append(
        f"Token encoders, walker_walk felzenszwalb segments (5 episodes x 100 frames, 1 held out), 2 CPU cores; update = "
        f"forward + backward + Adam of the whole model (selector, 11-layer encoder, both heads) on o_t and o_t+1.\n\n"
        f"| token encoder | update s, batch 128 | update s, batch 32 | {args.steps} steps at batch 32, s | "
        f"attention-weighted purity | uniform floor | selector success |\n|---|---|---|---|---|---|---|\n{table}\n\n"
        f"- pooled vs faithful update at batch 128: **{speedup:.1f}x faster**\n"
    )
    if args.evidence:
        sections.append(evidence_section(args.evidence))
    body = "\n".join(s for s in sections if s)
    print(body)
    if not args.no_write:
        write_section("pretrain-selector", body)


if __name__ == "__main__":
    main()
