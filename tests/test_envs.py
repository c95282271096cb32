"""Renderer, task registry and compositing, on every task."""

import numpy as np
import pytest

from ftd_pipeline.envs.backgrounds import ProceduralBackgrounds
from ftd_pipeline.envs.distracted import SKY, DistractedEnv, composite
from ftd_pipeline.envs.render import RenderSettings, ensure_backend
from ftd_pipeline.envs.tasks import TASKS, get_task
from ftd_pipeline.errors import FtdError

PAPER_TASKS = ["pendulum_swingup", "cartpole_swingup", "finger_spin", "hopper_stand", "hopper_hop",
               "cheetah_run", "walker_walk", "walker_run"]


def test_registry_holds_paper_tasks_and_franka():
    assert list(TASKS) == PAPER_TASKS + ["franka_reach"]
    assert get_task("finger_spin").action_repeat == 1 and get_task("finger_spin").clip_window == (20, 64)
    assert get_task("walker_walk").max_area == 2000 and get_task("cheetah_run").max_area == 300
    assert get_task("franka_reach").clip_window == (10, 74)
    assert get_task("walker_walk").episode_steps == 250
    with pytest.raises(FtdError, match="unknown task"):
        get_task("humanoid_dance")


def test_backend_is_picked_and_exported():
    import os

    assert ensure_backend() in ("egl", "osmesa")
    assert os.environ["MUJOCO_GL"] == os.environ["PYOPENGL_PLATFORM"]


@pytest.fixture(scope="module")
def backgrounds():
    return ProceduralBackgrounds()


@pytest.mark.parametrize("task", list(TASKS))
def test_compositing_leaves_agent_pixels_untouched(task, backgrounds):
    spec = get_task(task)
    env = DistractedEnv(spec, backgrounds, "train", seed=0)
    obs = env.reset(0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = env.step(rng.uniform(env.action_low, env.action_high))
    assert obs.image.shape == (84, 84, 3) and obs.image.dtype == np.uint8
    relevant = np.isin(obs.ids, env.labels.relevant_ids)
    background = np.isin(obs.ids, [SKY, *env.labels.floor_ids])
    assert relevant.sum() > 20, "the agent should be in view"
    assert background.sum() > 500, "sky and floor take part of the frame"
    np.testing.assert_array_equal(obs.image[relevant], obs.clean[relevant])
    np.testing.assert_array_equal(obs.image[background], backgrounds.clip(env.episode_clip(0), (84, 84)).frame(3)[background])
    assert np.isfinite(obs.reward) and obs.state.dtype == np.float32


def test_keep_floor_only_replaces_sky(backgrounds):
    env = DistractedEnv(get_task("walker_walk"), backgrounds, "train", seed=0, replace_floor=False)
    obs = env.reset(0)
    floor = np.isin(obs.ids, env.labels.floor_ids)
    assert floor.any()
    np.testing.assert_array_equal(obs.image[floor], obs.clean[floor])


def test_composite_is_vectorised_and_exact():
    rng = np.random.default_rng(0)
    ids = rng.integers(-1, 4, size=(84, 84)).astype(np.int16)
    clean = rng.integers(0, 256, size=(84, 84, 3), dtype=np.uint8)
    bg = rng.integers(0, 256, size=(84, 84, 3), dtype=np.uint8)
    replaced = np.array([True, False, True, False, False])  # sky and geom 1
    out = composite(clean, ids, bg, replaced)
    expected = clean.copy()
    for y in range(84):
        for x in range(84):
            if ids[y, x] in (-1, 1):
                expected[y, x] = bg[y, x]
    np.testing.assert_array_equal(out, expected)


def test_tuned_render_matches_stock_look(backgrounds):
    spec = get_task("walker_walk")
    tuned = DistractedEnv(spec, backgrounds, "train", seed=0)
    stock = DistractedEnv(spec, backgrounds, "train", seed=0, settings=RenderSettings(tuned=False))
    a, b = tuned.reset(1), stock.reset(1)
    assert np.abs(a.clean.astype(int) - b.clean).mean() < 1.0  # under 1/255 per channel on average
    # Coarser capsules move a few silhouette pixels; each render keeps its own exact ground truth.
    assert (a.ids == b.ids).mean() > 0.99


def test_test_split_uses_held_out_clips(backgrounds):
    train = DistractedEnv(get_task("cartpole_swingup"), backgrounds, "train", seed=0)
    test = DistractedEnv(get_task("cartpole_swingup"), backgrounds, "test", seed=0)
    assert [train.episode_clip(e) for e in (0, 1, 80)] == [0, 1, 0]
    assert [test.episode_clip(e) for e in (0, 1, 20)] == [80, 81, 80]
