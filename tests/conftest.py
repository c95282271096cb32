import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ftd_pipeline.envs.render import ensure_backend

# Tests that import dm_control directly need the backend chosen first, as the CLI does.
ensure_backend()


def run_ftd(*args, env=None, cwd=None, timeout=600):
    """Run the real `ftd` console entry point in a fresh process."""
    return subprocess.run(
        [sys.executable, "-c", "from ftd_pipeline.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        cwd=cwd,
        timeout=timeout,
    )


def dataset_digest(root: Path) -> str:
    """Hash of every frame, as LeRobot reads it back, plus the ground truth."""
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data import ground_truth

    data = ds.load(root)
    digest = hashlib.sha256()
    for i in range(len(data)):
        item = data[i]
        digest.update((item[ds.IMAGE_KEY].numpy() * 255).round().astype(np.uint8).tobytes())
        digest.update(item["action"].numpy().tobytes())
        digest.update(item["next.reward"].numpy().tobytes())
    for e in range(data.meta.total_episodes):
        ids, clean = ground_truth.read_episode(root, e)
        digest.update(ids.tobytes())
        digest.update(clean.tobytes())
    return digest.hexdigest()


@pytest.fixture(scope="session")
def walker_dataset(tmp_path_factory):
    """Two short walker_walk episodes, collected once for the read-only tests."""
    from ftd_pipeline.data.collect import CollectConfig, collect

    root = tmp_path_factory.mktemp("collect") / "walker"
    collect(CollectConfig(task="walker_walk", out=root, episodes=2, steps=20, seed=3, quiet=True))
    return root
