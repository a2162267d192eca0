"""The robosuite side of mimicgen_policy: one place that builds the environment, so the
scripted expert (generate.py) and the evaluation client (evaluate.py) see the same world.

The arm takes robosuite's OSC_POSE controller with absolute, world-frame input: an action is
[x, y, z, axis-angle (3), gripper] with the gripper -1 open, +1 closed, the layout of
robomimic's "_abs" datasets. Images follow the OpenCV convention (row 0 at the top).
"""

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import robosuite  # noqa: E402
from robosuite import macros  # noqa: E402
from robosuite.controllers import load_composite_controller_config  # noqa: E402

macros.IMAGE_CONVENTION = "opencv"

TASKS = {"stack": "Stack", "lift": "Lift"}
IN_HAND = "robot0_eye_in_hand"
EXTERNAL = "agentview"
# robosuite's eye-in-hand camera has a 75 degree field of view; the policy sees more of the
# table with a wider one, as the paper widens it.
DEFAULT_FOVY = 90.0
# robosuite mounts the eye-in-hand camera 5 cm beside the gripper's axis, looking along it; the
# gripper's fingers and a held cube then hide the table on one side of the image. On the axis
# (0, 0, 0 in the hand's frame: the hand's origin, about 10 cm above the grip site) the view is
# centred on the gripper, so a turn of the gripper turns the image about its centre.
DEFAULT_IN_HAND_POS = (0.05, 0.0, 0.0)
OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def controller_config():
    """OSC_POSE with absolute world-frame goals (robosuite's default gains and limits)."""
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = cfg["body_parts"]["right"]
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    return cfg


def make_env(task, image_size, fovy=DEFAULT_FOVY, horizon=400, in_hand_pos=DEFAULT_IN_HAND_POS):
    """The task's environment with both cameras at `image_size` pixels, the eye-in-hand camera
    with field of view `fovy` at `in_hand_pos` in the hand's frame."""
    if task not in TASKS:
        raise SystemExit(f"unknown task '{task}': one of {', '.join(TASKS)}")
    kwargs = dict(
        robots="Panda",
        controller_configs=controller_config(),
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_names=[IN_HAND, EXTERNAL],
        camera_heights=image_size,
        camera_widths=image_size,
        control_freq=20,
        horizon=horizon,
        ignore_done=True,
        hard_reset=False,
        reward_shaping=False,
    )
    env = robosuite.make(TASKS[task], **kwargs)
    env.equi_fovy = fovy
    env.equi_in_hand_pos = np.asarray(in_hand_pos, dtype=np.float64)
    env.equi_env_args = {
        "env_name": TASKS[task],
        "type": 1,
        "env_version": robosuite.__version__,
        "env_kwargs": {
            **{k: v for k, v in kwargs.items()},
            "camera_fovy": {IN_HAND: fovy},
            "camera_pos": {IN_HAND: [float(v) for v in in_hand_pos]},
            "image_convention": "opencv",
        },
    }
    return env


def reset(env, seed):
    """Resets `env` to the episode of `seed` (object placement and arm noise) and sets the
    eye-in-hand camera's field of view and position; returns the first observation."""
    env.rng = np.random.default_rng(seed)
    env.placement_initializer.rng = np.random.default_rng(seed)
    obs = env.reset()
    model = env.sim.model
    cam = model.camera_name2id(IN_HAND)
    if model.cam_fovy[cam] != env.equi_fovy or np.any(model.cam_pos[cam] != env.equi_in_hand_pos):
        model.cam_fovy[cam] = env.equi_fovy
        model.cam_pos[cam] = env.equi_in_hand_pos
        env.sim.forward()  # the camera's world pose follows the model's
        obs = env._get_observations(force_update=True)
    return obs


def policy_obs(obs):
    """The robomimic keys the policy reads, from a robosuite observation."""
    out = {k: np.asarray(obs[k]) for k in OBS_KEYS}
    out[IN_HAND + "_image"] = obs[IN_HAND + "_image"]
    out[EXTERNAL + "_image"] = obs[EXTERNAL + "_image"]
    return out


def env_args_json(env):
    return json.dumps(env.equi_env_args, default=str)
