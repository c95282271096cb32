"""Writing and reading collected episodes as LeRobot v3.0 datasets, one atomic commit per episode.

LeRobot keeps its parquet writers open until `finalize()`, and updates `info.json` before
the episode index is flushed, so a process killed mid-episode leaves a dataset that does
not load. Each episode is therefore its own short write session (resume, add frames,
save, finalize), wrapped in a journal: the small metadata files are copied aside first
and restored, with every file the session added removed, if the session did not finish.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import io
import json
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ftd_pipeline.data import ground_truth

INFO = Path("meta/info.json")
JOURNAL = ".ftd_journal"
COLLECT_CONFIG = "ftd_collect.json"
IMAGE_KEY = "observation.image"


@dataclass
class EpisodeRecord:
    """One collected episode: T frames and their ground truth."""

    episode_index: int
    clip_id: int
    images: np.ndarray  # (T, H, W, 3) uint8, distracted
    clean: np.ndarray  # (T, H, W, 3) uint8, same render without background
    ids: np.ndarray  # (T, H, W) int16 ground-truth geom ids
    states: np.ndarray  # (T, S) float32
    actions: np.ndarray  # (T, A) float32
    rewards: np.ndarray  # (T,) float32, reward after the action
    dones: np.ndarray  # (T,) bool

    def __len__(self) -> int:
        return len(self.images)


def features(state_dim: int, action_dim: int, height: int, width: int, video: bool) -> dict:
    return {
        IMAGE_KEY: {
            "dtype": "video" if video else "image",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "background.clip": {"dtype": "int64", "shape": (1,), "names": None},
    }


def is_dataset(root: Path) -> bool:
    return (Path(root) / INFO).is_file()


@functools.cache
def video_backend() -> str:
    """torchcodec when it loads, else pyav; probed quietly (torchcodec prints a traceback
    when FFmpeg's shared libraries are missing, and LeRobot would probe it again)."""
    try:
        with open(os.devnull, "w") as devnull, contextlib.redirect_stderr(devnull), contextlib.redirect_stdout(io.StringIO()):
            import torchcodec  # noqa: F401
        return "torchcodec"
    except Exception:
        return "pyav"


def _lerobot_dataset_class():
    # One "Map" bar per episode would bury our own progress bar. LeRobot re-enables the
    # bars after each metadata read, so they are switched off where `datasets` reads it.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's banner, per episode, otherwise
    warnings.filterwarnings("ignore", message="Cannot enable progress bars")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def load(root: Path, repo_id: str | None = None):
    """Open a dataset for reading through LeRobot's own API."""
    LeRobotDataset = _lerobot_dataset_class()

    root = Path(root)
    recover(root)
    repo_id = repo_id or read_collect_config(root).get("repo_id", f"ftd/{root.name}")
    return LeRobotDataset(repo_id, root=root, video_backend=video_backend())


def read_collect_config(root: Path) -> dict:
    path = Path(root) / COLLECT_CONFIG
    return json.loads(path.read_text()) if path.is_file() else {}


def write_json_atomic(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=True))
    os.replace(tmp, path)


def _all_files(root: Path) -> list[str]:
    return sorted(
        str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and JOURNAL not in p.parts
    )


def _begin(root: Path) -> int:
    """Record the dataset's files and save the metadata a write session rewrites in place.

    Returns the fd of the journal's lock, held until `_end`: a reader that finds a journal
    waits on it, and rolls back only a session whose process is gone.
    """
    journal = root / JOURNAL
    shutil.rmtree(journal, ignore_errors=True)
    (journal / "saved").mkdir(parents=True)
    lock = os.open(journal / "lock", os.O_CREAT | os.O_RDWR)
    fcntl.flock(lock, fcntl.LOCK_EX)
    meta = root / "meta"
    # Episode index files are only ever added; the rest (info, stats, tasks) is rewritten.
    for path in meta.rglob("*"):
        if path.is_file() and "episodes" not in path.relative_to(meta).parts:
            target = journal / "saved" / path.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
    write_json_atomic(journal / "files.json", {"files": _all_files(root)})
    return lock


def _end(root: Path, lock: int) -> None:
    shutil.rmtree(root / JOURNAL)
    os.close(lock)


def recover(root: Path) -> bool:
    """Undo a write session whose process died; True when there was one to undo."""
    journal = Path(root) / JOURNAL
    if not (journal / "files.json").is_file():
        return False
    lock = os.open(journal / "lock", os.O_CREAT | os.O_RDWR)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a live writer finishes its episode first
        if not (journal / "files.json").is_file():
            return False  # it did, and committed
        _rollback(Path(root), journal)
        return True
    finally:
        os.close(lock)


def _rollback(root: Path, journal: Path) -> None:
    before = set(json.loads((journal / "files.json").read_text())["files"])
    for rel in _all_files(root):
        if rel not in before:
            (root / rel).unlink()
    saved = journal / "saved"
    for path in saved.rglob("*"):
        if path.is_file():
            shutil.copy2(path, root / path.relative_to(saved))
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), reverse=True):
        if JOURNAL not in folder.parts and not any(folder.iterdir()):
            folder.rmdir()
    shutil.rmtree(journal)


def committed_episodes(root: Path) -> int:
    if not is_dataset(root):
        return 0
    return int(json.loads((root / INFO).read_text())["total_episodes"])


class EpisodeWriter:
    """Appends episodes to a LeRobot dataset (and its ground truth), each atomically."""

    def __init__(self, root: Path, repo_id: str, fps: int, features: dict, task: str, labels: dict, config: dict):
        self.root = Path(root)
        self.repo_id = repo_id
        self.fps = fps
        self.features = features
        self.task = task
        self.labels = labels  # ground-truth id table, stored with the ground truth
        self.config = config  # how the dataset was collected, stored beside it

    def _session(self, root: Path):
        LeRobotDataset = _lerobot_dataset_class()

        if is_dataset(root):
            return LeRobotDataset.resume(self.repo_id, root=root, video_backend=video_backend())
        return LeRobotDataset.create(
            self.repo_id,
            fps=self.fps,
            features=self.features,
            root=root,
            use_videos=self.features[IMAGE_KEY]["dtype"] == "video",
            video_backend=video_backend(),
        )

    def write(self, record: EpisodeRecord) -> None:
        first = not is_dataset(self.root)
        if first:
            # The first episode is written beside the root and renamed into place, so the
            # root exists only once it holds a complete episode.
            target = self.root.with_name(f".{self.root.name}.partial")
            shutil.rmtree(target, ignore_errors=True)
            target.parent.mkdir(parents=True, exist_ok=True)
            lock = None
        else:
            target = self.root
            lock = _begin(self.root)
        try:
            dataset = self._session(target)
            for t in range(len(record)):
                dataset.add_frame(
                    {
                        IMAGE_KEY: record.images[t],
                        "observation.state": record.states[t],
                        "action": record.actions[t],
                        "next.reward": record.rewards[t : t + 1],
                        "next.done": record.dones[t : t + 1],
                        "background.clip": np.array([record.clip_id], dtype=np.int64),
                        "task": self.task,
                    }
                )
            dataset.save_episode()
            dataset.finalize()
            shutil.rmtree(target / "images", ignore_errors=True)  # LeRobot's emptied PNG staging
            ground_truth.write_episode(target, record.episode_index, record.ids, record.clean, self.labels)
            if first:
                write_json_atomic(target / COLLECT_CONFIG, self.config)
                os.replace(target, self.root)  # replaces an empty --out folder too
        except BaseException:
            if first:
                shutil.rmtree(target, ignore_errors=True)
            else:
                _rollback(self.root, self.root / JOURNAL)
                os.close(lock)
            raise
        if lock is not None:
            _end(self.root, lock)


def episode_frames(dataset, episode: int) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of one episode, decoded by LeRobot (PNG or video)."""
    start = int(dataset.meta.episodes[episode]["dataset_from_index"])
    end = int(dataset.meta.episodes[episode]["dataset_to_index"])
    frames = [dataset[i][IMAGE_KEY] for i in range(start, end)]
    return np.stack([(f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in frames])


def episode_sources(dataset, episode: int) -> dict:
    """The dataset files an episode's frames come from, with size and mtime, to notice changes."""
    meta = dataset.meta
    ep = meta.episodes[episode]
    paths = [meta.data_path.format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])]
    for key in meta.video_keys:
        paths.append(meta.video_path.format(
            video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"], file_index=ep[f"videos/{key}/file_index"]))
    return {"episode": episode, "files": [_signature(dataset.root, p) for p in paths]}


def _signature(root: Path, rel: str) -> list:
    stat = (Path(root) / rel).stat()
    return [rel, stat.st_size, stat.st_mtime_ns]


def sources_unchanged(root: Path, source: dict) -> bool:
    try:
        return all(_signature(root, rel) == [rel, size, mtime] for rel, size, mtime in source["files"])
    except (OSError, KeyError, ValueError, TypeError):
        return False
