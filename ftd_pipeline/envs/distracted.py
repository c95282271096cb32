"""A task with a distracting video background, rendered with exact ground-truth object ids.

MuJoCo's segmentation render of the same camera says which pixels are sky, floor or
agent; sky and (by default) floor pixels take the background clip's frame. The id map
is the ground truth that later stages score segmenters and the selector against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ftd_pipeline.envs.backgrounds import BackgroundSource
from ftd_pipeline.envs.render import FrameRenderer, RenderSettings
from ftd_pipeline.envs.tasks import TaskSpec, load_environment

SKY = -1  # id of pixels where no geom is hit (MuJoCo's skybox)
FLOOR_NAMES = ("floor", "ground")
_MJOBJ_GEOM = 5  # mujoco.mjtObj.mjOBJ_GEOM, without importing mujoco at module load


@dataclass(frozen=True)
class SceneLabels:
    """What each geom id in the ground-truth map is, and which ids matter to the task."""

    geom_names: list[str]
    body_names: list[str]  # body of each geom
    labels: list[str]  # per geom: "agent", "target", "floor" or "scene"

    @property
    def relevant_ids(self) -> list[int]:
        return [i for i, label in enumerate(self.labels) if label in ("agent", "target")]

    @property
    def floor_ids(self) -> list[int]:
        return [i for i, label in enumerate(self.labels) if label == "floor"]

    def to_attrs(self) -> dict:
        return {
            "geom_names": self.geom_names,
            "body_names": self.body_names,
            "labels": self.labels,
            "relevant_ids": self.relevant_ids,
            "floor_ids": self.floor_ids,
            "sky_id": SKY,
        }


def scene_labels(physics) -> SceneLabels:
    """Label geoms: anything on a moving body is the agent (or the target), the rest is scene."""
    model = physics.model
    geom_names, body_names, labels = [], [], []
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        geom_name = model.id2name(geom, "geom") or f"geom{geom}"
        body_name = model.id2name(body, "body") or f"body{body}"
        if body != 0:
            label = "target" if body_name.startswith("target") else "agent"
        elif geom_name in FLOOR_NAMES:
            label = "floor"
        else:
            label = "scene"
        geom_names.append(geom_name)
        body_names.append(body_name)
        labels.append(label)
    return SceneLabels(geom_names, body_names, labels)


def object_ids(segmentation: np.ndarray) -> np.ndarray:
    """Geom id per pixel (int16), SKY where no geom is hit."""
    objid, objtype = segmentation[..., 0], segmentation[..., 1]
    return np.where(objtype == _MJOBJ_GEOM, objid, SKY).astype(np.int16)


def composite(clean: np.ndarray, ids: np.ndarray, background: np.ndarray, replaced: np.ndarray) -> np.ndarray:
    """Background pixels where `replaced[ids + 1]` holds (index 0 is the sky), else the render."""
    mask = replaced[ids.astype(np.intp) + 1]
    return np.where(mask[..., None], background, clean)


def episode_seed(seed: int, episode: int) -> int:
    """Independent, reproducible seed per episode: any worker can produce any episode."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


@dataclass
class Observation:
    image: np.ndarray  # composited frame, uint8 (H, W, 3)
    clean: np.ndarray  # the same render without the background, uint8 (H, W, 3)
    ids: np.ndarray  # ground-truth geom id per pixel, int16 (H, W)
    state: np.ndarray  # proprioceptive observation, float32
    reward: float = 0.0
    done: bool = False


class DistractedEnv:
    """One task, one background source split, frames of `settings` size with ground truth."""

    def __init__(
        self,
        spec: TaskSpec,
        backgrounds: BackgroundSource,
        split: str = "train",
        seed: int = 0,
        settings: RenderSettings | None = None,
        replace_floor: bool = True,
    ):
        self.spec = spec
        self.seed = seed
        self.backgrounds = backgrounds
        self.clip_ids = backgrounds.clip_ids(split)
        self.settings = settings or RenderSettings(camera_id=spec.camera_id)
        self.env = load_environment(spec, random_seed=seed)
        self.renderer = FrameRenderer(self.env.physics, self.settings)
        self.labels = scene_labels(self.env.physics)
        replaced = np.zeros(len(self.labels.labels) + 1, dtype=bool)
        replaced[0] = True  # sky
        if replace_floor:
            replaced[np.asarray(self.labels.floor_ids, dtype=np.intp) + 1] = True
        self._replaced = replaced
        self._clip = None
        self._t = 0
        spec_ = self.env.action_spec()
        self.action_low = np.asarray(spec_.minimum, dtype=np.float32) * np.ones(spec_.shape, np.float32)
        self.action_high = np.asarray(spec_.maximum, dtype=np.float32) * np.ones(spec_.shape, np.float32)

    @property
    def state_dim(self) -> int:
        return int(sum(np.prod(spec.shape, dtype=int) for spec in self.env.observation_spec().values()))

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def control_timestep(self) -> float:
        return float(self.env.control_timestep()) * self.spec.action_repeat

    def episode_clip(self, episode: int) -> int:
        """Clips cycle per episode through the split."""
        return self.clip_ids[episode % len(self.clip_ids)]

    def reset(self, episode: int) -> Observation:
        # dm_control tasks draw their initial state from task.random.
        self.env.task._random = np.random.RandomState(episode_seed(self.seed, episode))
        self._clip = self.backgrounds.clip(self.episode_clip(episode), (self.settings.height, self.settings.width))
        self._t = 0
        time_step = self.env.reset()
        return self._observe(time_step, reward=0.0)

    def step(self, action: np.ndarray) -> Observation:
        reward = 0.0
        for _ in range(self.spec.action_repeat):
            time_step = self.env.step(action)
            reward += time_step.reward or 0.0
            if time_step.last():
                break
        self._t += 1
        return self._observe(time_step, reward=reward)

    def _observe(self, time_step, reward: float) -> Observation:
        clean = self.renderer.rgb()
        ids = object_ids(self.renderer.segmentation())
        image = composite(clean, ids, self._clip.frame(self._t), self._replaced)
        state = np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in time_step.observation.values()])
        return Observation(image, clean, ids, state, float(reward), bool(time_step.last()))
