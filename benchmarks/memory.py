"""Memory benchmark: bytes per stored transition of the offline store against FTD's layout.

FTD's replay keeps, per frame, the k+1 = 10 masked images of each of 3 channels: 30 x 84 x 84
bytes. This store keeps one uint8 frame and k bit-packed masks. Writes benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

from ftd_pipeline.data.collect import CollectConfig, collect  # noqa: E402
from ftd_pipeline.data.offline import build_store  # noqa: E402
from ftd_pipeline.segment.stage import SegmenterSpec, segment_dataset  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "walker"
        collect(CollectConfig(task="walker_walk", out=root, episodes=2, steps=100, quiet=True))
        segment_dataset(root, SegmenterSpec(), quiet=True)
        store = build_store(root, "felzenszwalb", quiet=True)
    ours = store.training_bytes_per_step()
    h, w = store.shape
    ftd = 3 * (store.k + 1) * h * w
    body = (
        f"walker_walk, {len(store.frames)} frames, k = {store.k}, `python benchmarks/memory.py`.\n\n"
        f"| layout | bytes per stored transition |\n|---|---|\n"
        f"| FTD's replay: {3 * (store.k + 1)} masked {h}x{w} images | {ftd:,} |\n"
        f"| this store: frame + {store.k} bit-packed masks + valid, action, reward, indices | {ours:,} |\n\n"
        f"- **{ftd / ours:.2f}x smaller** (target >= 7x); stacks and next observations are built by index, "
        f"so no frame is stored twice. 100k transitions: {ftd * 1e5 / 2**30:.1f} GiB vs {ours * 1e5 / 2**30:.1f} GiB.\n"
    )
    print(body)
    if not args.no_write:
        write_section("memory (offline store)", body)


if __name__ == "__main__":
    main()
