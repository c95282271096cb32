"""franka_reach: a dm_control environment around the gymnasium-robotics Panda model.

Run headless with ``MUJOCO_GL=egl`` set by the caller.
"""

import numpy as np
import pytest

pytest.importorskip("dm_control")
if __import__("importlib").util.find_spec("gymnasium_robotics") is None:
    pytest.skip("gymnasium-robotics (Panda model) not installed", allow_module_level=True)

from dm_control.rl import control  # noqa: E402
from dm_control.utils import rewards  # noqa: E402

from ftd_pipeline.envs import franka  # noqa: E402

OBS_SHAPES = {
    "joint_positions": (7,),
    "joint_velocities": (7,),
    "end_effector_position": (3,),
    "target_position": (3,),
    "to_target": (3,),
}


@pytest.fixture(scope="module")
def env():
    return franka.load(random=0)


def test_constants_and_specs(env):
    assert franka.TARGET_BODY == "target"
    assert franka.FLOOR_GEOM == "floor"
    assert isinstance(env, control.Environment)
    assert env.control_timestep() == pytest.approx(0.02)
    assert round(franka.DEFAULT_TIME_LIMIT / env.control_timestep()) == 1000
    spec = env.action_spec()
    assert spec.shape == (7,)
    assert np.all(spec.minimum == -1.0) and np.all(spec.maximum == 1.0)
    assert {k: v.shape for k, v in env.observation_spec().items()} == OBS_SHAPES
    physics = env.physics
    assert physics.model.ncam >= 1
    assert physics.model.name2id(franka.TARGET_BODY, "body") >= 0
    assert physics.model.name2id(franka.FLOOR_GEOM, "geom") >= 0


def test_reset_and_random_steps(env):
    rng = np.random.default_rng(0)
    ts = env.reset()
    assert ts.first()
    assert list(ts.observation) == list(OBS_SHAPES)
    q0 = ts.observation["joint_positions"].copy()
    got = []
    for _ in range(100):
        ts = env.step(rng.uniform(-1.0, 1.0, size=7))
        got.append(ts.reward)
        for key, shape in OBS_SHAPES.items():
            value = ts.observation[key]
            assert value.shape == shape and value.dtype.kind == "f"
            assert np.all(np.isfinite(value))
    got = np.asarray(got)
    assert np.all(np.isfinite(got))
    assert np.all(got >= -0.01 - 1e-12) and np.all(got <= 1.0)
    obs = ts.observation
    np.testing.assert_allclose(
        obs["to_target"], obs["target_position"] - obs["end_effector_position"]
    )
    # Random actions move the arm visibly: every joint and the end effector.
    moved = np.abs(obs["joint_positions"] - q0)
    assert np.all(moved > 1e-3), moved
    assert moved.max() > 0.05, moved


def test_zero_action_holds_pose(env):
    ts = env.reset()
    q0 = ts.observation["joint_positions"].copy()
    for _ in range(50):
        ts = env.step(np.zeros(7))
    np.testing.assert_allclose(ts.observation["joint_positions"], q0, atol=1e-3)


def test_episode_has_1000_steps():
    env = franka.load(random=1, time_limit=0.2)  # short limit: 10 control steps
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(np.zeros(7))
        n += 1
    assert n == 10
    assert franka.DEFAULT_TIME_LIMIT == pytest.approx(1000 * env.control_timestep())


def test_reward_near_one_at_target(env):
    env.reset()
    physics = env.physics
    physics.set_target_position(physics.end_effector_position())
    physics.forward()
    assert physics.ee_target_distance() < 1e-9
    # Zero action: no control cost, the end effector stays at the target.
    ts = env.step(np.zeros(7))
    assert physics.ee_target_distance() < 0.01
    assert ts.reward == pytest.approx(1.0)
    # A full action costs 0.01 on top of the distance term.
    ts = env.step(np.ones(7))
    near = rewards.tolerance(physics.ee_target_distance(), bounds=(0.0, 0.01), margin=0.2)
    assert ts.reward == pytest.approx(near - 0.01)
    # Far from the target: reward near 0.
    physics.set_target_position(physics.end_effector_position() + [0.0, 0.0, 0.5])
    physics.forward()
    assert env.task.get_reward(physics) < 0.01


def test_same_seed_same_episode_different_seed_different_target():
    obs_a = franka.load(random=7).reset().observation
    obs_b = franka.load(random=7).reset().observation
    obs_c = franka.load(random=8).reset().observation
    for key in OBS_SHAPES:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    assert not np.allclose(obs_a["target_position"], obs_c["target_position"])
    assert not np.allclose(obs_a["joint_positions"], obs_c["joint_positions"])
    for obs in (obs_a, obs_c):
        t = obs["target_position"]
        assert np.all(t >= franka.TARGET_LOW) and np.all(t <= franka.TARGET_HIGH)


def test_successive_episodes_differ(env):
    t1 = env.reset().observation["target_position"]
    t2 = env.reset().observation["target_position"]
    assert not np.allclose(t1, t2)


def test_segmentation_shows_target_arm_floor_and_sky():
    env = franka.load(random=0)
    physics = env.physics
    physics.model.vis.quality.shadowsize = 256
    physics.model.vis.quality.offsamples = 0
    env.reset()
    rgb = physics.render(84, 84, camera_id=0)
    assert rgb.shape == (84, 84, 3) and rgb.dtype == np.uint8
    seg = physics.render(84, 84, camera_id=0, segmentation=True)
    assert seg.shape == (84, 84, 2)
    geom_ids, obj_types = seg[..., 0], seg[..., 1]
    is_geom = obj_types == 5  # mjOBJ_GEOM
    visible = set(np.unique(geom_ids[is_geom]).tolist())
    model = physics.model
    floor = model.name2id(franka.FLOOR_GEOM, "geom")
    target = model.name2id(franka.TARGET_GEOM, "geom")
    assert model.geom_bodyid[target] == model.name2id(franka.TARGET_BODY, "body")
    assert floor in visible
    assert target in visible
    assert np.sum(is_geom & (geom_ids == target)) >= 9  # the ball is several pixels wide
    arm = {g for g in visible if model.id2name(model.geom_bodyid[g], "body").startswith("panda0_")}
    assert len(arm) >= 5, visible
    assert np.sum(is_geom & np.isin(geom_ids, list(arm))) > 84 * 84 // 20
    # Collision geoms (group 3) are never drawn; empty pixels are sky (id -1).
    assert all(model.geom_group[g] != 3 for g in visible)
    assert np.any(geom_ids == -1)


def test_does_not_import_gymnasium_robotics(env):
    import sys

    assert "gymnasium_robotics" not in sys.modules


def test_missing_package_is_an_ftd_error(monkeypatch):
    from ftd_pipeline.errors import FtdError

    franka._assets.cache_clear()
    monkeypatch.setattr(franka.importlib.util, "find_spec", lambda name: None)
    try:
        with pytest.raises(FtdError) as info:
            franka.load(random=0)
    finally:
        franka._assets.cache_clear()
    assert "gymnasium-robotics" in str(info.value) and "\n" not in str(info.value)
