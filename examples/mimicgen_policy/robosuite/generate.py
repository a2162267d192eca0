"""Scripted-expert demonstrations of robosuite Stack or Lift in robomimic's HDF5 layout.

    python generate.py --task stack --demos 100 --image-size 40 --output stack.hdf5 [--workers 2]

Actions are absolute world-frame [pos, axis-angle, gripper] (robomimic "_abs" layout);
observations hold both cameras, the gripper pose (robot0_eef_quat xyzw) and finger positions;
`mask/train` and `mask/valid` split the demos 90/10. Only successful episodes are kept; the
expert's success rate over the seeds it tried goes into `data.attrs["expert"]` and onto stdout.
With `--workers N` the seeds run in N processes, each with its own environment, and the file keeps
the first successful seeds from `--seed` on, in seed order. robosuite carries some state across
the soft resets of one environment, so a seed's episode can differ slightly (a step or a
millimetre) between runs with different worker counts. With `--perturb SIGMA` the expert
executes its positions off the recorded ones by a random walk of standard deviation SIGMA
metres (DART), so the demonstrations show how to return to the expert's path.
"""

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

import h5py
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402
from expert import Expert  # noqa: E402

IMAGE_KEYS = (common.IN_HAND + "_image", common.EXTERNAL + "_image")


def episode(env, task, seed, max_steps, perturb):
    """One expert episode: (success, per-step observations, recorded actions, states, rewards)."""
    obs = common.reset(env, seed)
    expert = Expert(env, task, np.random.default_rng(seed), perturb=perturb)
    steps, actions, states, rewards = [], [], [], []
    for _ in range(max_steps):
        steps.append(common.policy_obs(obs))
        states.append(env.sim.get_state().flatten())
        executed, recorded = expert.act(obs)
        actions.append(recorded)
        obs, reward, _, _ = env.step(executed)
        success = bool(env._check_success())
        rewards.append(float(success))
        if success and expert.phase == 7:
            return True, steps, actions, states, rewards
    return False, steps, actions, states, rewards


_worker = {}


def _init_worker(task, image_size, fovy, in_hand_pos, max_steps, perturb):
    env = common.make_env(task, image_size, fovy, in_hand_pos=in_hand_pos)
    _worker.update(env=env, task=task, max_steps=max_steps, perturb=perturb)


def _run_seed(seed):
    w = _worker
    return (seed,) + episode(w["env"], w["task"], seed, w["max_steps"], w["perturb"])


def _env_args(_):
    return common.env_args_json(_worker["env"])


def episodes(a):
    """(env_args JSON, an iterator of (seed, success, steps, actions, states, rewards)) over
    the seeds from `a.seed` on, in seed order, run by `a.workers` processes."""
    init = (a.task, a.image_size, a.fovy, a.in_hand_pos, a.max_steps, a.perturb)
    if a.workers <= 1:
        _init_worker(*init)
        seeds = iter(range(a.seed, 2**31))
        return _env_args(None), (_run_seed(s) for s in seeds)
    pool = mp.get_context("spawn").Pool(a.workers, _init_worker, init)
    env_args = pool.map(_env_args, [None])[0]

    def rounds():
        first = a.seed
        try:
            while True:  # rounds of 2 seeds per worker, answered in seed order
                n = 2 * a.workers
                yield from pool.imap(_run_seed, range(first, first + n))
                first += n
        finally:
            pool.terminate()

    return env_args, rounds()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="stack", choices=sorted(common.TASKS))
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--fovy", type=float, default=common.DEFAULT_FOVY, help="eye-in-hand field of view (degrees)")
    p.add_argument(
        "--in-hand-pos",
        type=float,
        nargs=3,
        default=common.DEFAULT_IN_HAND_POS,
        metavar=("X", "Y", "Z"),
        help="eye-in-hand camera position in the hand's frame (robosuite's: 0.05 0 0; on the gripper's axis: 0 0 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument(
        "--perturb",
        type=float,
        default=0.0,
        help="DART: executed positions off the recorded ones by a random walk of this standard deviation (m)",
    )
    p.add_argument("--workers", type=int, default=1, help="processes, each with its own environment")
    p.add_argument("--output", required=True)
    a = p.parse_args()
    if os.path.exists(a.output):
        raise SystemExit(f"{a.output} exists; nothing was overwritten")
    start = time.time()
    env_args, runs = episodes(a)
    tmp = a.output + ".partial"
    tried, kept, total = 0, 0, 0
    with h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        for seed, ok, steps, actions, states, rewards in runs:
            if kept == a.demos:
                break
            tried += 1
            if not ok:
                print(f"seed {seed}: the expert failed ({len(steps)} steps); not kept", flush=True)
                continue
            g = data.create_group(f"demo_{kept}")
            g.attrs["num_samples"] = len(steps)
            g.attrs["seed"] = seed
            g.create_dataset("actions", data=np.array(actions, dtype=np.float64))
            g.create_dataset("states", data=np.array(states, dtype=np.float64))
            g.create_dataset("rewards", data=np.array(rewards, dtype=np.float64))
            dones = np.zeros(len(steps), dtype=np.int64)
            dones[-1] = 1
            g.create_dataset("dones", data=dones)
            o = g.create_group("obs")
            for k in steps[0]:
                v = np.stack([s[k] for s in steps])
                if k in IMAGE_KEYS:
                    o.create_dataset(k, data=v.astype(np.uint8), compression="gzip", chunks=(1,) + v.shape[1:])
                else:
                    o.create_dataset(k, data=v.astype(np.float64))
            kept += 1
            total += len(steps)
            rate = (time.time() - start) / total
            print(f"demo {kept}/{a.demos} (seed {seed}): {len(steps)} steps, {rate:.3f} s per step", flush=True)
        data.attrs["total"] = total
        runs.close()
        data.attrs["env_args"] = env_args
        expert = {
            "tried": tried,
            "succeeded": kept,
            "success_rate": kept / tried,
            "seconds": time.time() - start,
            "perturb": a.perturb,
        }
        data.attrs["expert"] = json.dumps(expert)
        names = [f"demo_{i}" for i in range(kept)]
        n_valid = max(1, kept // 10) if kept > 1 else 0
        m = f.create_group("mask")
        m.create_dataset("train", data=np.array(names[: kept - n_valid], dtype="S"))
        m.create_dataset("valid", data=np.array(names[kept - n_valid :], dtype="S"))
    os.replace(tmp, a.output)
    print(json.dumps({"output": a.output, "task": a.task, "demos": kept, "steps": total, "expert": expert}))


if __name__ == "__main__":
    main()
