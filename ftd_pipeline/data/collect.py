"""`ftd collect`: roll out a policy in a distracted task and commit each episode to a dataset.

Workers render episodes in parallel (each episode is seeded on its own, so which worker
makes it does not matter); the main process commits them in episode order.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ftd_pipeline.data import dataset as ds
from ftd_pipeline.envs.backgrounds import SPLITS, make_background_source
from ftd_pipeline.envs.render import RenderSettings, ensure_backend
from ftd_pipeline.envs.tasks import TaskSpec, get_task
from ftd_pipeline.errors import FtdError
from ftd_pipeline.parallel import worker_pool

# Options that decide what the frames are: a resumed run must match them.
_IDENTITY = ("task", "seed", "steps", "policy", "split", "backgrounds", "video", "stock_render", "replace_floor")


@dataclass
class CollectConfig:
    task: str
    out: Path
    episodes: int = 10
    seed: int = 0
    steps: int | None = None  # agent steps per episode; None = the task's full episode
    policy: str = "random"
    split: str = "train"
    backgrounds: str = "procedural"
    workers: int = 1
    video: bool = False
    resume: bool = False
    overwrite: bool = False
    stock_render: bool = False
    replace_floor: bool = True
    quiet: bool = False
    spec: TaskSpec = field(init=False, repr=False)

    def __post_init__(self):
        self.out = Path(self.out)
        self.spec = get_task(self.task)
        if self.episodes < 1:
            raise FtdError(f"--episodes must be at least 1 (got {self.episodes})")
        if self.workers < 1:
            raise FtdError(f"--workers must be at least 1 (got {self.workers})")
        if self.split not in SPLITS:
            raise FtdError(f"unknown split {self.split!r}; choose one of: {', '.join(SPLITS)}")
        full = self.spec.episode_steps
        if self.steps is None:
            self.steps = full
        elif not 1 <= self.steps <= full:
            raise FtdError(f"--steps must be between 1 and {full} (the full {self.task} episode), got {self.steps}")
        if self.policy != "random":
            path = Path(self.policy)
            if not path.is_file():
                raise FtdError(f"--policy must be 'random' or a checkpoint file; {path} does not exist")
            raise FtdError(
                f"--policy {path}: policy checkpoints are written by `ftd finetune`, which this version does not have yet"
            )

    def identity(self) -> dict:
        return {key: getattr(self, key) for key in _IDENTITY}

    def render_settings(self) -> RenderSettings:
        return RenderSettings(camera_id=self.spec.camera_id, tuned=not self.stock_render)


class RandomPolicy:
    """Uniform actions, drawn from the episode's own generator (reproducible per episode)."""

    def __init__(self, low: np.ndarray, high: np.ndarray):
        self.low, self.high = low, high

    def __call__(self, observation, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.low, self.high).astype(np.float32)


def make_env(config: CollectConfig, source=None):
    from ftd_pipeline.envs.distracted import DistractedEnv

    source = source or make_background_source(config.backgrounds)
    return DistractedEnv(
        config.spec, source, config.split, config.seed, config.render_settings(), config.replace_floor
    )


def rollout(env, policy, episode: int, steps: int) -> ds.EpisodeRecord:
    from ftd_pipeline.envs.distracted import episode_seed

    rng = np.random.default_rng([episode_seed(env.seed, episode), 1])
    obs = env.reset(episode)
    images, clean, ids, states, actions, rewards, dones = [], [], [], [], [], [], []
    for t in range(steps):
        action = policy(obs, rng)
        nxt = env.step(action)
        images.append(obs.image)
        clean.append(obs.clean)
        ids.append(obs.ids)
        states.append(obs.state)
        actions.append(action)
        rewards.append(nxt.reward)
        dones.append(nxt.done or t == steps - 1)
        obs = nxt
        if nxt.done:
            break
    return ds.EpisodeRecord(
        episode_index=episode,
        clip_id=env.episode_clip(episode),
        images=np.stack(images),
        clean=np.stack(clean),
        ids=np.stack(ids),
        states=np.stack(states),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, dtype=np.float32),
        dones=np.asarray(dones, dtype=bool),
    )


# Per-process state of a worker: its own environment (and GL context).
_worker: dict = {}


def _init_worker(config: CollectConfig) -> None:
    env = make_env(config)
    _worker.update(config=config, env=env, policy=RandomPolicy(env.action_low, env.action_high))


def _worker_rollout(episode: int) -> ds.EpisodeRecord:
    return rollout(_worker["env"], _worker["policy"], episode, _worker["config"].steps)


def _prepare_out(config: CollectConfig) -> int:
    """Check --out and return how many episodes it already holds that this run keeps."""
    out = config.out
    if out.exists() and not out.is_dir():
        raise FtdError(f"--out {out} is a file, not a dataset folder")
    if not out.exists() or not any(out.iterdir()):
        return 0
    if not ds.is_dataset(out):
        raise FtdError(f"--out {out} exists and is not an ftd dataset; refusing to touch it (choose another folder)")
    if config.overwrite:
        import shutil

        shutil.rmtree(out)
        return 0
    if not config.resume:
        raise FtdError(f"--out {out} already holds a dataset; pass --resume to continue it or --overwrite to replace it")
    previous = ds.read_collect_config(out)
    mismatch = {k: (previous.get(k), v) for k, v in config.identity().items() if k in previous and previous[k] != v}
    if mismatch:
        detail = ", ".join(f"{k}: dataset has {old!r}, asked {new!r}" for k, (old, new) in mismatch.items())
        raise FtdError(f"--resume: {out} was collected with other settings ({detail})")
    ds.recover(out)
    return ds.committed_episodes(out)


def collect(config: CollectConfig) -> dict:
    """Collect `config.episodes` episodes into `config.out`; returns a summary."""
    source = make_background_source(config.backgrounds)
    clips = source.clip_ids(config.split)
    source.clip(clips[0], (84, 84))  # fail now on an unreadable source, not inside a worker
    done = _prepare_out(config)
    ensure_backend()
    todo = list(range(done, config.episodes))
    summary = {"dataset": str(config.out), "kept_episodes": done, "new_episodes": len(todo), "frames": 0}
    if not todo:
        summary["seconds"] = 0.0
        return summary

    env = make_env(config, source)
    settings = env.settings
    writer = ds.EpisodeWriter(
        config.out,
        repo_id=f"ftd/{config.out.name}",
        fps=max(1, round(1.0 / env.control_timestep)),
        features=ds.features(env.state_dim, env.action_dim, settings.height, settings.width, config.video),
        task=config.task,
        labels=env.labels.to_attrs(),
        config={**config.identity(), "repo_id": f"ftd/{config.out.name}", "control_timestep": env.control_timestep,
                "background_source": source.name, "render": asdict(settings)},
    )
    start = time.perf_counter()
    progress = tqdm(total=len(todo), desc=f"collect {config.task}", unit="episode", disable=config.quiet or None)
    # Spawned, not forked: each worker opens its own GL context.
    with worker_pool(config.workers, _init_worker, (config,)) as pool, progress:
        if pool is None:
            policy = RandomPolicy(env.action_low, env.action_high)
            records = (rollout(env, policy, e, config.steps) for e in todo)
        else:
            del env  # the workers render; free this GL context
            records = pool.imap(_worker_rollout, todo)
        for record in records:
            writer.write(record)
            summary["frames"] += len(record)
            progress.update(1)
    summary["seconds"] = round(time.perf_counter() - start, 2)
    summary["frames_per_second"] = round(summary["frames"] / max(summary["seconds"], 1e-9), 1)
    return summary
