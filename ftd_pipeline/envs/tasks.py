"""The task registry: the paper's 8 DeepMind Control tasks plus a Franka reach task."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from ftd_pipeline.errors import FtdError


@dataclass(frozen=True)
class TaskSpec:
    """A task and the per-task defaults every stage reads (see DESIGN.md, paper facts)."""

    name: str
    domain: str
    task: str
    action_repeat: int = 4
    env_steps: int = 1000  # physics control steps per episode, as in DMC
    camera_id: int = 0
    # Mask-filter defaults (segment stage): area bounds in pixels and the clip window
    # [lo, hi) in pixels on both axes; a mask with no pixel inside it is dropped.
    min_area: int = 100
    max_area: int = 300
    clip_window: tuple[int, int] = (0, 84)

    @property
    def episode_steps(self) -> int:
        """Agent steps (frames) per full episode."""
        return self.env_steps // self.action_repeat


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("pendulum_swingup", "pendulum", "swingup"),
        TaskSpec("cartpole_swingup", "cartpole", "swingup"),
        # FTD's code runs finger with action repeat 1.
        TaskSpec("finger_spin", "finger", "spin", action_repeat=1, clip_window=(20, 64)),
        TaskSpec("hopper_stand", "hopper", "stand", max_area=2000),
        TaskSpec("hopper_hop", "hopper", "hop", max_area=2000),
        TaskSpec("cheetah_run", "cheetah", "run"),
        TaskSpec("walker_walk", "walker", "walk", max_area=2000),
        TaskSpec("walker_run", "walker", "run", max_area=2000),
        TaskSpec("franka_reach", "franka", "reach", max_area=2000, clip_window=(10, 74)),
    )
}


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise FtdError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None


def load_environment(spec: TaskSpec, random_seed: int = 0):
    """The dm_control environment of a task (imports MuJoCo: call ensure_backend() first)."""
    if spec.domain == "franka":
        from ftd_pipeline.envs import franka

        return franka.load(random=random_seed)
    from dm_control import suite

    # dm_control's cheetah model uses a MuJoCo attribute that logs a deprecation warning.
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.ERROR)
    try:
        return suite.load(spec.domain, spec.task, task_kwargs={"random": random_seed})
    finally:
        absl.setLevel(level)
