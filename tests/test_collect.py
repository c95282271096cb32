"""`ftd collect`: dataset layout through LeRobot, ground truth, determinism, resume."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import dataset_digest, run_ftd

from ftd_pipeline.data import dataset as ds
from ftd_pipeline.data import ground_truth
from ftd_pipeline.data.collect import CollectConfig, collect


def test_dataset_loads_with_lerobot_api(walker_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = LeRobotDataset("ftd/walker", root=walker_dataset)
    assert data.meta.total_episodes == 2 and len(data) == 40
    item = data[0]
    assert item["observation.image"].shape == (3, 84, 84)
    assert item["observation.image"].dtype.is_floating_point
    assert item["observation.state"].shape == (24,)  # walker: orientations 14, height 1, velocity 9
    assert item["action"].shape == (6,)
    assert item["next.done"].dtype == __import__("torch").bool
    assert item["background.clip"].dtype == __import__("torch").int64
    assert item["task"] == "walker_walk"
    assert data.features["observation.image"]["dtype"] == "image"  # lossless PNG by default


def test_episode_lengths_done_flags_and_clips(walker_dataset):
    data = ds.load(walker_dataset)
    for e in range(2):
        ep = data.meta.episodes[e]
        assert ep["length"] == 20
        rows = data.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
        done = np.array(rows["next.done"])
        assert done[-1] and not done[:-1].any()
        clips = set(np.array(rows["background.clip"]).tolist())
        assert clips == {e}  # train clips cycle per episode, one clip per episode


def test_ground_truth_matches_frames(walker_dataset):
    data = ds.load(walker_dataset)
    labels = ground_truth.labels(walker_dataset)
    assert labels["labels"][labels["geom_names"].index("floor")] == "floor"
    assert set(labels["relevant_ids"]) == set(range(1, 8))  # walker's 7 body geoms
    for e in range(2):
        ids, clean = ground_truth.read_episode(walker_dataset, e)
        assert ids.shape == (20, 84, 84) and ids.dtype == np.int16
        assert clean.shape == (20, 84, 84, 3) and clean.dtype == np.uint8
        assert ids.shape[0] == data.meta.episodes[e]["length"]
        frame = (data[data.meta.episodes[e]["dataset_from_index"]]["observation.image"].permute(1, 2, 0).numpy() * 255)
        frame = frame.round().astype(np.uint8)
        agent = ground_truth.relevant_mask(ids[0], labels["relevant_ids"])
        assert agent.sum() > 50
        # Agent pixels in the stored frame are the clean render; the background differs.
        np.testing.assert_array_equal(frame[agent], clean[0][agent])
        assert np.abs(frame[~agent].astype(int) - clean[0][~agent]).mean() > 10


def test_same_seed_same_bytes_any_worker_count(walker_dataset, tmp_path):
    # The fixture ran in this process with one worker; this run uses two spawned workers.
    again = tmp_path / "walker"
    collect(CollectConfig(task="walker_walk", out=again, episodes=2, steps=20, seed=3, workers=2, quiet=True))
    assert dataset_digest(again) == dataset_digest(walker_dataset)
    other = tmp_path / "other"
    collect(CollectConfig(task="walker_walk", out=other, episodes=1, steps=20, seed=4, quiet=True))
    first = ds.load(other)[0]["observation.image"]
    assert not np.array_equal(first.numpy(), ds.load(walker_dataset)[0]["observation.image"].numpy())


def _kill_during_episode(out, episodes, committed):
    """Start `ftd collect`, SIGKILL it while episode `committed` is being written."""
    proc = subprocess.Popen(
        [sys.executable, "-c", "from ftd_pipeline.cli import main; main()", "collect", "--task", "walker_walk",
         "--episodes", str(episodes), "--steps", "40", "--seed", "5", "--out", str(out), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    # While an episode is written, the journal holds the info.json of the committed ones.
    saved_info = out / ds.JOURNAL / "saved" / ds.INFO
    deadline = time.time() + 300
    try:
        while time.time() < deadline and proc.poll() is None:
            if committed == 0 and out.with_name(f".{out.name}.partial").exists():
                break
            if committed > 0 and (out / ds.JOURNAL / "files.json").exists():
                try:
                    if json.loads(saved_info.read_text())["total_episodes"] == committed:
                        break
                except (OSError, ValueError):
                    pass  # the journal is being written or removed
            time.sleep(0.005)
        assert proc.poll() is None, "collect finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()


@pytest.mark.parametrize("committed", [0, 2])
def test_killed_collect_resumes(tmp_path, committed):
    out = tmp_path / "walker"
    _kill_during_episode(out, 3, committed)
    if committed:
        # The killed episode's writes are undone on open: the committed ones load.
        data = ds.load(out)
        assert data.meta.total_episodes == committed and len(data) == 40 * committed
    else:
        assert not out.exists()  # a first episode is renamed into place only when complete
    result = run_ftd("collect", "--task", "walker_walk", "--episodes", 3, "--steps", 40, "--seed", 5,
                     "--out", out, "--resume", "--quiet")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["kept_episodes"] == committed and summary["new_episodes"] == 3 - committed
    straight = tmp_path / "straight"
    collect(CollectConfig(task="walker_walk", out=straight, episodes=3, steps=40, seed=5, quiet=True))
    assert dataset_digest(out) == dataset_digest(straight)
    assert not (out / ds.JOURNAL).exists()


def test_resume_extends_and_refuses_other_settings(walker_dataset, tmp_path):
    import shutil

    root = tmp_path / "walker"
    shutil.copytree(walker_dataset, root)
    result = run_ftd("collect", "--task", "walker_walk", "--episodes", 2, "--steps", 20, "--seed", 4,
                     "--out", root, "--resume")
    assert result.returncode == 2 and "seed" in result.stderr
    result = run_ftd("collect", "--task", "walker_walk", "--episodes", 3, "--steps", 20, "--seed", 3,
                     "--out", root, "--resume", "--quiet")
    assert result.returncode == 0, result.stderr
    extended, original = ds.load(root), ds.load(walker_dataset)
    assert extended.meta.total_episodes == 3 and len(extended) == 60
    # The first two episodes are unchanged by the extension.
    for i in range(0, 40, 7):
        assert np.array_equal(extended[i]["observation.image"].numpy(), original[i]["observation.image"].numpy())
    assert ground_truth.read_episode(root, 1)[0].tobytes() == ground_truth.read_episode(walker_dataset, 1)[0].tobytes()
    assert ground_truth.read_episode(root, 2)[0].shape == (20, 84, 84)


def test_config_file_supplies_options_and_cli_overrides(tmp_path):
    config = tmp_path / "collect.yaml"
    config.write_text("task: cartpole_swingup\nepisodes: 1\nsteps: 7\nseed: 1\nout: ignored\n")
    out = tmp_path / "cartpole"
    result = run_ftd("collect", "--config", config, "--out", out, "--quiet")
    assert result.returncode == 0, result.stderr
    assert ds.read_collect_config(out)["task"] == "cartpole_swingup"
    assert ds.load(out).meta.episodes[0]["length"] == 7
    assert not (tmp_path / "ignored").exists()


def test_show_writes_contact_sheet(walker_dataset, tmp_path):
    import cv2

    out = tmp_path / "sheet.png"
    result = run_ftd("show", walker_dataset, "--episode", 1, "--frames", 5, "--out", out)
    assert result.returncode == 0, result.stderr
    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[0] > 4 * 84 * 2 and sheet.shape[1] > 5 * 84 * 2


def test_video_mode_round_trips_through_lerobot_decoder(tmp_path):
    out = tmp_path / "video"
    collect(CollectConfig(task="walker_walk", out=out, episodes=1, steps=12, video=True, quiet=True))
    data = ds.load(out)
    assert data.meta.video_keys == [ds.IMAGE_KEY]
    frame = (data[6][ds.IMAGE_KEY].permute(1, 2, 0).numpy() * 255).round()
    ids, clean = ground_truth.read_episode(out, 0)
    agent = ground_truth.relevant_mask(ids[6], ground_truth.labels(out)["relevant_ids"])
    assert frame.shape == (84, 84, 3)
    assert np.abs(frame[agent] - clean[6][agent]).mean() < 25  # lossy, but the same picture
