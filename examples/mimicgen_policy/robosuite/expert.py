"""A scripted expert for robosuite's Stack and Lift with the absolute OSC_POSE controller.

It grasps cube A (the red one) from above with the gripper turned to the cube's nearest face,
lifts it, and for Stack carries it over cube B, lowers it and lets go. Every action is an
absolute world-frame goal [pos, axis-angle, gripper] of the grip site, moved toward the phase's
waypoint by at most `speed` metres per step, so the arm follows a smooth path.

A perturbed expert (`perturb` > 0) executes its position plus a slowly varying random offset
(each horizontal axis an AR(1) process with standard deviation `perturb` metres and a 10-step
correlation time), while the clean action is what a demonstration records (DART, Laskey et al.
2017): the demonstrations then show the gripper off the expert's path and the action that
brings it back, the states a learned policy drifts into. The offset fades out (the same
10-step time) once the expert lowers the carried cube onto cube B, so the place and the
release happen on the expert's path.
"""

import numpy as np
from scipy.spatial.transform import Rotation

CUBE_A_HALF = 0.02
CUBE_B_HALF = 0.025


def _yaw_of_quat_xyzw(q):
    return Rotation.from_quat(q).as_euler("xyz")[2]


def _wrap_quarter(a):
    """The angle congruent to `a` modulo 90 degrees in (-45, 45]."""
    return (a + np.pi / 4) % (np.pi / 2) - np.pi / 4


class Expert:
    def __init__(self, env, task, rng, speed=0.015, noise=0.002, perturb=0.0):
        self.env, self.task, self.rng = env, task, rng
        self.speed, self.noise, self.perturb = speed, noise, perturb
        self.offset = np.zeros(3)
        site = env.robots[0].eef_site_id["right"]
        self.site = site
        self.pos = np.array(env.sim.data.site_xpos[site])
        self.rot0 = np.array(env.sim.data.site_xmat[site]).reshape(3, 3)
        self.rot = self.rot0
        self.gripper = -1.0
        self.phase, self.wait = 0, 0
        self.carry = None
        self.top = None

    def _site_pos(self):
        return np.array(self.env.sim.data.site_xpos[self.site])

    def _toward(self, target):
        d = target - self.pos
        n = np.linalg.norm(d)
        self.pos = target.copy() if n <= self.speed else self.pos + d * (self.speed / n)
        return n <= self.speed and np.linalg.norm(target + self.offset - self._site_pos()) < 0.006

    def act(self, obs):
        """The next action, from the current observation (with the cubes' poses): the pair
        (action to execute, action to record), equal for an unperturbed expert."""
        a = np.array(obs["cubeA_pos"])
        if self.top is None:
            self.top = a[2] + 0.10
        top = self.top
        if self.phase == 0:  # over cube A, turned to its faces
            g_yaw = np.arctan2(self.rot0[1, 0], self.rot0[0, 0])
            turn = _wrap_quarter(_yaw_of_quat_xyzw(obs["cubeA_quat"]) - g_yaw)
            self.rot = Rotation.from_euler("z", turn).as_matrix() @ self.rot0
            if self._toward(np.array([a[0], a[1], top])):
                self.phase = 1
        elif self.phase == 1:  # down to the grasp
            if self._toward(np.array([a[0], a[1], a[2] - 0.002])):
                self.phase = 2
        elif self.phase == 2:  # close
            self.gripper = 1.0
            self.wait += 1
            if self.wait >= 10:
                self.phase, self.wait = 3, 0
        elif self.phase == 3:  # lift
            if self._toward(np.array([self.pos[0], self.pos[1], top])):
                self.carry = self._site_pos() - a
                self.phase = 4 if self.task == "stack" else 7
        elif self.phase == 4:  # over cube B
            b = np.array(obs["cubeB_pos"])
            over = b + self.carry
            if self._toward(np.array([over[0], over[1], top])):
                self.phase = 5
        elif self.phase == 5:  # lower onto cube B
            b = np.array(obs["cubeB_pos"])
            place = b + self.carry
            place[2] = b[2] + CUBE_B_HALF + CUBE_A_HALF + self.carry[2] + 0.008
            if self._toward(place):
                self.phase = 6
        elif self.phase == 6:  # let go
            self.gripper = -1.0
            self.wait += 1
            if self.wait >= 6:
                self.phase, self.wait = 7, 0
        else:  # hold still (Lift: holding the cube up)
            self._toward(self.pos)
        jitter = self.rng.normal(0.0, self.noise, 3) if self.noise > 0 else 0.0
        aa = Rotation.from_matrix(self.rot).as_rotvec()
        clean = np.concatenate([self.pos + jitter, aa, [self.gripper]])
        if self.perturb <= 0:
            return clean, clean
        decay = np.exp(-1 / 10)  # 10-step correlation time
        if self.phase >= 5:  # lowering onto cube B and letting go: the offset fades out
            self.offset[:2] *= decay
        else:
            step = self.rng.normal(0.0, self.perturb * np.sqrt(1 - decay * decay), 2)
            self.offset[:2] = decay * self.offset[:2] + step
        executed = clean.copy()
        executed[:3] += self.offset
        return executed, clean
