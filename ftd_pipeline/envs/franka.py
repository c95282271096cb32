"""``franka_reach``: a Franka Emika Panda reaching task as a dm_control environment.

The arm model (meshes, kinematic chain, position actuators) is the one shipped by
gymnasium-robotics for FrankaKitchen (``envs/assets/kitchen_franka/franka_assets``);
this module only composes a small scene around it (floor, skybox, lights, a fixed
camera and a red target ball) and defines the task.  The environment is used like a
``dm_control.suite`` environment::

    env = load(random=0)
    ts = env.reset()
    ts = env.step(np.zeros(7))
    frame = env.physics.render(84, 84, camera_id=0)

Reward (as in FTD's Franka reach)::

    tolerance(|ee - target|, bounds=(0, 0.01), margin=0.2) - 0.01 * mean(action ** 2)

so it lies in [-0.01, 1].
"""

from __future__ import annotations

import collections
import functools
import importlib.util
import re
from pathlib import Path

import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards
from dm_env import specs

from ftd_pipeline.errors import FtdError

TARGET_BODY = "target"
FLOOR_GEOM = "floor"
TARGET_GEOM = "target"
END_EFFECTOR_SITE = "end_effector"

# Physics runs at the assets' 2 ms timestep; 10 sub-steps give a 20 ms control step,
# and 20 s episodes have 1000 control steps, like the DMC suite's episodes.
PHYSICS_TIMESTEP = 0.002
N_SUB_STEPS = 10
CONTROL_TIMESTEP = 0.02  # = PHYSICS_TIMESTEP * N_SUB_STEPS
DEFAULT_TIME_LIMIT = 20.0  # seconds -> 1000 control steps

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
FINGER_ACTUATORS = ("r_gripper_finger_joint", "l_gripper_finger_joint")

# Action a in [-1, 1]^7 -> position-servo targets  qpos + ACTION_SCALE * a  (clipped to
# each actuator's ctrlrange and joint range).  The arm bodies are gravity compensated,
# so a zero action holds the arm still and does not let it sag; with the assets' servo
# gains (kp 870/120) and joint damping (100/10) a saturated action drives a joint at
# roughly 0.8-1.1 rad/s,
# i.e. the mapping behaves like a bounded joint-velocity command.  A delta from the
# *measured* position (rather than from the previous command) keeps the task Markov in
# (qpos, qvel) and cannot wind up against joint limits or obstacles.  0.1 rad is where
# the shoulder servos reach their force limit (870 * 0.1 = 87 Nm), so larger scales
# would only saturate.
ACTION_SCALE = 0.1

# Panda "ready" pose expressed in this chain's joint conventions (the gymnasium-robotics
# chain rotates link6 by ~pi/2 compared with franka_description, so its joint6 zero is
# the standard model's 1.571).  End effector ends up at about (0.31, 0, 0.49), pointing
# down.
READY_QPOS = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 0.0, 0.785])
INIT_QPOS_NOISE = 0.1  # rad, uniform per joint at each episode start

# Target centres are drawn uniformly from this box (metres, arm base at the origin,
# arm facing +x), which lies well inside the Panda's reach and above the floor.
TARGET_LOW = np.array([0.30, -0.30, 0.10])
TARGET_HIGH = np.array([0.65, 0.30, 0.55])
TARGET_RADIUS = 0.05

# The fixed camera (the model's only camera, id 0): 1.32 m from its look-at point,
# 40 degrees round from the arm's front (+x) towards +y and 25 degrees above the
# horizontal.  Chosen so that at 84x84 the whole target box and the arm in ~97% of
# configurations that put the end effector in that box are in view; the arm fills
# about 60% of the frame height in the ready pose, the ball is 5-8 px across.
#
# Lighting: no light casts shadows and the floor has no reflection.  Both are extra
# passes over the ~136k-triangle visual meshes (on llvmpipe they cut 84x84 RGB renders
# from ~70 to ~20 frames/s) and both land on floor pixels, which the pipeline's
# wrapper replaces by segmentation anyway.  ``physics.model.light_castshadow[:] = 1``
# turns shadows back on for a given physics.
CAMERA_POS = np.array([1.35, 0.79, 0.88])
CAMERA_LOOKAT = np.array([0.43, 0.02, 0.32])
CAMERA_FOVY = 45.0

_FRANKA_ASSETS = ("envs", "assets", "kitchen_franka", "franka_assets")
_MESHDIR = "franka_assets/meshes"  # as set by the compiler tag of assets.xml


def _franka_assets_dir() -> Path:
    """Folder of the Panda assets, found without importing gymnasium_robotics."""
    try:
        spec = importlib.util.find_spec("gymnasium_robotics")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        raise FtdError(
            "franka_reach needs the Franka Panda model from gymnasium-robotics: "
            "pip install gymnasium-robotics==1.4.2"
        )
    for location in spec.submodule_search_locations:
        folder = Path(location).joinpath(*_FRANKA_ASSETS)
        if (folder / "chain.xml").is_file():
            return folder
    raise FtdError(
        "gymnasium-robotics is installed but has no kitchen_franka/franka_assets folder; "
        "install gymnasium-robotics==1.4.2"
    )


@functools.lru_cache(maxsize=1)
def _assets() -> dict[str, bytes]:
    """The included MJCF files and meshes, keyed as the composed XML refers to them."""
    folder = _franka_assets_dir()
    chain = (folder / "chain.xml").read_text()
    # Gravity compensation on every Panda body (see ACTION_SCALE); the attribute has no
    # default-class form, so it is added to the body tags of the included chain.
    chain, n_bodies = re.subn(r"<body\s+name=", '<body gravcomp="1" name=', chain)
    if n_bodies < 10:
        raise FtdError(f"unexpected Panda chain.xml in {folder}: {n_bodies} bodies found")
    # MuJoCo's asset dict keeps only file base names, and visual/ and collision/ hold
    # meshes with the same names: give them unique names in assets.xml and the dict.
    declared = (folder / "assets.xml").read_text()
    declared, n_meshes = re.subn(
        r'file="(visual|collision)/([^"/]+\.stl)"', r'file="\1_\2"', declared
    )
    if n_meshes < 10:
        raise FtdError(f"unexpected Panda assets.xml in {folder}: {n_meshes} meshes found")
    assets = {
        "panda_assets.xml": declared.encode(),
        "panda_actuator.xml": (folder / "actuator.xml").read_bytes(),
        "panda_chain.xml": chain.encode(),
    }
    for mesh in sorted((folder / "meshes").glob("*/*.stl")):
        assets[f"{_MESHDIR}/{mesh.parent.name}_{mesh.name}"] = mesh.read_bytes()
    return assets


def _camera_xyaxes(pos: np.ndarray, lookat: np.ndarray) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``lookat`` with z up."""
    forward = lookat - pos
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    return " ".join(f"{v:.6f}" for v in (*right, *up))


def _scene_xml() -> str:
    cam_pos = " ".join(f"{v:.4f}" for v in CAMERA_POS)
    target_pos = " ".join(f"{v:.4f}" for v in (TARGET_LOW + TARGET_HIGH) / 2)
    return f"""
<mujoco model="franka_reach">
  <include file="panda_assets.xml"/>
  <include file="panda_actuator.xml"/>
  <option timestep="{PHYSICS_TIMESTEP}"/>

  <visual>
    <headlight ambient=".4 .4 .4" diffuse=".6 .6 .6" specular="0.1 0.1 0.1"/>
    <map znear=".01"/>
    <quality shadowsize="1024"/>
  </visual>

  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1=".4 .6 .8" rgb2="0 0 0"
             width="800" height="800" mark="random" markrgb="1 1 1"/>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4"
             width="300" height="300" mark="edge" markrgb=".2 .3 .4"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
    <material name="target" rgba=".9 .1 .1 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.6 0.6 2.5" dir="-0.1 -0.2 -1" directional="false"
           diffuse=".6 .6 .6" specular=".2 .2 .2" castshadow="false"/>
    <light name="fill" pos="2 -1 2" dir="-1 0.5 -1" directional="true"
           diffuse=".25 .25 .25" specular="0 0 0" castshadow="false"/>
    <camera name="fixed" pos="{cam_pos}" xyaxes="{_camera_xyaxes(CAMERA_POS, CAMERA_LOOKAT)}"
            fovy="{CAMERA_FOVY}"/>
    <geom name="{FLOOR_GEOM}" type="plane" size="3 3 .1" material="grid"/>
    <include file="panda_chain.xml"/>
    <body name="{TARGET_BODY}" mocap="true" pos="{target_pos}">
      <geom name="{TARGET_GEOM}" type="sphere" size="{TARGET_RADIUS}" material="target"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


class Physics(mujoco.Physics):
    """Physics with the quantities the reach task reads."""

    def arm_qpos(self) -> np.ndarray:
        return self.named.data.qpos[list(ARM_JOINTS)].copy()

    def arm_qvel(self) -> np.ndarray:
        return self.named.data.qvel[list(ARM_JOINTS)].copy()

    def end_effector_position(self) -> np.ndarray:
        return self.named.data.site_xpos[END_EFFECTOR_SITE].copy()

    def target_position(self) -> np.ndarray:
        return self.named.data.xpos[TARGET_BODY].copy()

    def set_target_position(self, position) -> None:
        """Moves the target (a mocap body); call ``forward()`` before reading positions."""
        self.named.data.mocap_pos[TARGET_BODY] = position

    def ee_to_target(self) -> np.ndarray:
        return self.target_position() - self.end_effector_position()

    def ee_target_distance(self) -> float:
        return float(np.linalg.norm(self.ee_to_target()))


def make_physics() -> Physics:
    return Physics.from_xml_string(_scene_xml(), assets=_assets())


class Reach(base.Task):
    """Move the end effector to a randomly placed ball."""

    def __init__(self, random=None):
        super().__init__(random=random)
        self._action = np.zeros(len(ARM_ACTUATORS))

    def action_spec(self, physics):
        n = len(ARM_ACTUATORS)
        return specs.BoundedArray(
            shape=(n,), dtype=np.float64, minimum=-np.ones(n), maximum=np.ones(n),
            name="arm_joint_deltas",
        )

    def initialize_episode(self, physics):
        # physics.reset() already ran: qvel = 0, mocap at its model position.
        qpos = READY_QPOS + self.random.uniform(-INIT_QPOS_NOISE, INIT_QPOS_NOISE, size=7)
        lo, hi = physics.named.model.jnt_range[list(ARM_JOINTS)].T
        qpos = np.clip(qpos, lo, hi)
        physics.named.data.qpos[list(ARM_JOINTS)] = qpos
        physics.named.data.ctrl[list(ARM_ACTUATORS)] = qpos
        physics.named.data.ctrl[list(FINGER_ACTUATORS)] = 0.0  # fingers stay closed
        physics.set_target_position(self.random.uniform(TARGET_LOW, TARGET_HIGH))
        self._action = np.zeros(len(ARM_ACTUATORS))
        super().initialize_episode(physics)

    def before_step(self, action, physics):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._action = action
        # Servo targets stay inside both the actuators' ctrlrange and the joint range,
        # so a saturated action does not keep pressing a joint into its limit.
        ctrl_lo, ctrl_hi = physics.named.model.actuator_ctrlrange[list(ARM_ACTUATORS)].T
        jnt_lo, jnt_hi = physics.named.model.jnt_range[list(ARM_JOINTS)].T
        target = physics.arm_qpos() + ACTION_SCALE * action
        physics.named.data.ctrl[list(ARM_ACTUATORS)] = np.clip(
            target, np.maximum(ctrl_lo, jnt_lo), np.minimum(ctrl_hi, jnt_hi)
        )

    def get_observation(self, physics):
        obs = collections.OrderedDict()
        obs["joint_positions"] = physics.arm_qpos()
        obs["joint_velocities"] = physics.arm_qvel()
        obs["end_effector_position"] = physics.end_effector_position()
        obs["target_position"] = physics.target_position()
        obs["to_target"] = physics.ee_to_target()
        return obs

    def get_reward(self, physics):
        near = rewards.tolerance(physics.ee_target_distance(), bounds=(0.0, 0.01), margin=0.2)
        return float(near - 0.01 * np.mean(np.square(self._action)))


def load(
    random: int | np.random.RandomState | None = None,
    time_limit: float = DEFAULT_TIME_LIMIT,
    environment_kwargs: dict | None = None,
) -> control.Environment:
    """The ``franka_reach`` environment (1000 control steps of 20 ms by default)."""
    physics = make_physics()
    task = Reach(random=random)
    kwargs = dict(environment_kwargs or {})
    if "control_timestep" not in kwargs:
        kwargs.setdefault("n_sub_steps", N_SUB_STEPS)
    return control.Environment(physics, task, time_limit=time_limit, **kwargs)
