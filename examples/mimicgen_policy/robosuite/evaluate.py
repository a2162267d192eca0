"""Closed-loop evaluation in robosuite of a policy served by `mimicgen_policy serve`.

    python evaluate.py --port 8000 --episodes 50 --out runs/robosuite/eval

Runs seeded episodes of the task the policy was trained on (read from the server's metadata:
the demonstration file's env_args give the task, cameras and eye-in-hand field of view), with
actions from the server through openpi-client's WebsocketClientPolicy: one request per action
chunk, each chunk's absolute [pos, axis-angle, gripper] actions executed as they are, its
diffusion noise seeded from the episode's seed and the chunk's index. An
episode succeeds when robosuite's own success check passes. Writes summary.json, summary.md
(success, the episodes that grasped and lifted the cube to pick, lengths, latency; for Stack,
how close the lifted cube came to the cube to stack on and how often the gripper let go of
it),
rollout.gif (episode 0: eye-in-hand and agentview side by side) and failure.gif (the first
failed episode of the first client process) into --out.
"""

import argparse
import collections
import json
import math
import multiprocessing as mp
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# Evaluation episodes use seeds from here on, apart from the demonstrations' (0, 1, ...).
EVAL_SEED_OFFSET = 1_000_000


def wilson_95(k, n):
    if n == 0:
        return (0.0, 0.0)
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def env_settings(meta, args):
    """Task, image size, field of view and eye-in-hand position: the training file's, else the
    options'."""
    trained = meta.get("trained_on") or {}
    kwargs = (trained.get("env_args") or {}).get("env_kwargs") or {}
    import common

    names = {v: k for k, v in common.TASKS.items()}
    task = args.task or names.get(trained.get("env_name"))
    if task is None:
        raise SystemExit("the server's policy was not trained on a robosuite file: pass --task")
    size = kwargs.get("camera_heights", meta["image_size"])
    if size != meta["image_size"]:
        raise SystemExit(f"the file's cameras are {size} px but the policy takes {meta['image_size']} px")
    fovy = (kwargs.get("camera_fovy") or {}).get(common.IN_HAND, args.fovy or common.DEFAULT_FOVY)
    pos = (kwargs.get("camera_pos") or {}).get(common.IN_HAND, common.DEFAULT_IN_HAND_POS)
    return task, size, fovy, tuple(pos)


def run_episodes(job):
    """Episodes `seeds` against the server; frames of the first if `record`."""
    host, port, task, size, fovy, in_hand_pos, seeds, max_steps, record = job
    import common
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    env = common.make_env(task, size, fovy, horizon=max_steps, in_hand_pos=in_hand_pos)
    client = WebsocketClientPolicy(host=host, port=port)
    meta = client.get_server_metadata()
    n_obs = meta["n_obs_steps"]
    out = []
    for i, seed in enumerate(seeds):
        obs = common.reset(env, seed)
        history = collections.deque(maxlen=n_obs)
        chunk, calls, frames = [], [], []
        success, steps, env_seconds = False, 0, 0.0
        grasped = lifted = False
        held, closest, drops = False, None, 0
        for t in range(max_steps):
            o = common.policy_obs(obs)
            if record:
                frames.append(np.concatenate([o[common.IN_HAND + "_image"], o[common.EXTERNAL + "_image"]], axis=1))
            while len(history) < n_obs:
                history.append(o)
            history.append(o)
            if not chunk:
                keys = meta["observation"].keys()
                if n_obs == 1:
                    request = {k: o[k] for k in keys}
                else:
                    request = {k: np.stack([h[k] for h in history]) for k in keys}
                request["__episode_start__"] = t == 0
                # The chunk's diffusion noise from the episode's seed and the call's index, so an
                # evaluation repeats whatever other clients the server is answering.
                request[meta["noise_seed_key"]] = seed * 1000 + len(calls)
                start = time.perf_counter()
                reply = client.infer(request)
                calls.append((1e3 * (time.perf_counter() - start), reply["server_timing"]["infer_ms"]))
                chunk = list(reply["actions"].astype(np.float64))
            start = time.perf_counter()
            obs, _, _, _ = env.step(chunk.pop(0))
            env_seconds += time.perf_counter() - start
            steps = t + 1
            g, l = stages(env)
            grasped, lifted = grasped or g, lifted or l
            gap = place_gap(env)
            if gap is not None and l:
                closest = gap if closest is None else min(closest, gap)
            drops += int(held and not g)
            held = g and l
            if env._check_success():
                success = True
                break
        # Worker 0 keeps the frames of its first episode and of its first failure.
        keep = record and (i == 0 or (not success and not any(not r["success"] and r["frames"] for r in out)))
        out.append({"seed": seed, "success": success, "steps": steps, "calls": calls, "grasped": grasped,
                    "lifted": lifted, "closest_cm": None if closest is None else 100 * closest,
                    "drops": drops, "env_seconds": env_seconds, "frames": frames if keep else []})
        print(f"episode seed {seed}: {'success' if success else 'failure'} in {steps} steps", flush=True)
    return out


def stages(env):
    """(the gripper holds the cube to pick, that cube is 4 cm above the table), as robosuite's
    staged rewards test them."""
    cube = env.cubeA if hasattr(env, "cubeA") else env.cube
    body = env.sim.model.body_name2id(cube.root_body)
    grasped = env._check_grasp(gripper=env.robots[0].gripper, object_geoms=cube)
    lifted = env.sim.data.body_xpos[body][2] > env.table_offset[2] + 0.04
    return bool(grasped), bool(lifted)


def place_gap(env):
    """Stack: the horizontal distance (m) from the cube to pick to the cube to stack it on;
    None for Lift."""
    if not hasattr(env, "cubeB"):
        return None
    a, b = (env.sim.data.body_xpos[env.sim.model.body_name2id(c.root_body)] for c in (env.cubeA, env.cubeB))
    return float(np.linalg.norm(a[:2] - b[:2]))


def save_gif(path, frames, every=2):
    from PIL import Image

    images = [Image.fromarray(f).resize((f.shape[1] * 3, f.shape[0] * 3), Image.NEAREST) for f in frames[::every]]
    images[0].save(path, save_all=True, append_images=images[1:], duration=100, loop=0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--task", default=None, help="stack or lift (default: the training file's)")
    p.add_argument("--fovy", type=float, default=None, help="eye-in-hand field of view (default: the training file's)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="episode k uses seed 1000000 + seed + k")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--workers", type=int, default=1, help="client processes, each with its own environment")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    meta = WebsocketClientPolicy(host=a.host, port=a.port).get_server_metadata()
    task, size, fovy, in_hand_pos = env_settings(meta, a)
    os.makedirs(a.out, exist_ok=True)
    seeds = [EVAL_SEED_OFFSET + a.seed + k for k in range(a.episodes)]
    parts = [seeds[w :: a.workers] for w in range(a.workers)]
    jobs = [
        (a.host, a.port, task, size, fovy, in_hand_pos, part, a.max_steps, w == 0)
        for w, part in enumerate(parts)
        if part
    ]
    start = time.time()
    if len(jobs) == 1:
        results = run_episodes(jobs[0])
    else:
        with mp.get_context("spawn").Pool(len(jobs)) as pool:
            results = [r for rs in pool.map(run_episodes, jobs) for r in rs]
    wall = time.time() - start
    results.sort(key=lambda r: r["seed"])
    first = next((r for r in results if r["frames"]), None)
    if first:
        save_gif(os.path.join(a.out, "rollout.gif"), first["frames"])
    failure = next((r for r in results if r["frames"] and not r["success"]), None)
    if failure:
        save_gif(os.path.join(a.out, "failure.gif"), failure["frames"])
    k, n = sum(r["success"] for r in results), len(results)
    lengths = [r["steps"] for r in results]
    ok_lengths = [r["steps"] for r in results if r["success"]]
    round_trips = [c[0] for r in results for c in r["calls"]]
    server = [c[1] for r in results for c in r["calls"]]
    env_steps = sum(lengths)
    summary = {
        "task": task,
        "policy": {k2: meta.get(k2) for k2 in ("method", "checkpoint", "checkpoint_step", "sampler", "precision", "n_obs_steps", "n_action_steps")},
        "trained_on": (meta.get("trained_on") or {}).get("path"),
        "image_size": size,
        "eye_in_hand_fovy": fovy,
        "eye_in_hand_pos": list(in_hand_pos),
        "episodes": n,
        "successes": k,
        "success_rate": k / max(n, 1),
        "success_ci95": wilson_95(k, n),
        "mean_episode_length": float(np.mean(lengths)) if lengths else 0.0,
        "mean_success_length": float(np.mean(ok_lengths)) if ok_lengths else None,
        "grasped": sum(r["grasped"] for r in results),
        "lifted": sum(r["lifted"] for r in results),
        "failure_gif_seed": failure["seed"] if failure else None,
        "policy_calls": len(round_trips),
        "policy_round_trip_ms_median": float(np.median(round_trips)) if round_trips else None,
        "policy_round_trip_ms_mean": float(np.mean(round_trips)) if round_trips else None,
        "server_infer_ms_median": float(np.median(server)) if server else None,
        "env_step_seconds_mean": sum(r["env_seconds"] for r in results) / max(env_steps, 1),
        "workers": len(jobs),
        "wall_seconds": wall,
        "per_episode": [
            {k2: r[k2] for k2 in ("seed", "success", "steps", "grasped", "lifted", "closest_cm", "drops")}
            for r in results
        ],
    }
    # Stack's failures that lifted the cube: how near the cube to stack on it came, and whether
    # the gripper let go of it on the way.
    held_fail = [r for r in results if not r["success"] and r["closest_cm"] is not None]
    if held_fail:
        summary["lifted_failures"] = {
            "episodes": len(held_fail),
            "closest_cm_median": float(np.median([r["closest_cm"] for r in held_fail])),
            "within_2cm": sum(r["closest_cm"] <= 2.0 for r in held_fail),
            "dropped": sum(r["drops"] > 0 for r in held_fail),
        }
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    lo, hi = summary["success_ci95"]
    ok_mean = f"{summary['mean_success_length']:.1f}" if ok_lengths else "none"
    md = (
        f"# {meta.get('method')} (step {meta.get('checkpoint_step')}) in robosuite {task}\n\n| | |\n|---|---|\n"
        f"| success | **{100 * k / max(n, 1):.1f}%** ({k}/{n}), 95% CI [{100 * lo:.1f}, {100 * hi:.1f}] |\n"
        f"| grasped the cube to pick / lifted it | {summary['grasped']}/{n} / {summary['lifted']}/{n} |\n"
        f"| episode length | {summary['mean_episode_length']:.1f} steps (successful: {ok_mean}) |\n"
        f"| policy round trip (median, through openpi-client) | {summary['policy_round_trip_ms_median']:.1f} ms |\n"
        f"| server inference (median) | {summary['server_infer_ms_median']:.1f} ms |\n"
        f"| robosuite step (mean) | {1e3 * summary['env_step_seconds_mean']:.1f} ms |\n"
        + (
            f"| failures that lifted the cube: closest approach to the cube to stack on (median) / within 2 cm / let go of it | "
            f"{lf['closest_cm_median']:.1f} cm over {lf['episodes']} / {lf['within_2cm']} / {lf['dropped']} |\n"
            if (lf := summary.get("lifted_failures"))
            else ""
        )
        + f"| trained on | {summary['trained_on']} |\n"
        f"| wall time | {wall:.1f} s ({len(jobs)} client process(es)) |\n\n![rollout](rollout.gif)\n"
        + (f"\nA failure (seed {failure['seed']}): ![failure](failure.gif)\n" if failure else "")
    )
    with open(os.path.join(a.out, "summary.md"), "w") as f:
        f.write(md)
    print(f"robosuite {task}: success {k}/{n} ({100 * k / max(n, 1):.1f}%, 95% CI [{100 * lo:.1f}, {100 * hi:.1f}]), "
          f"policy round trip {summary['policy_round_trip_ms_median']:.1f} ms, wall {wall:.0f} s; report in {a.out}")


if __name__ == "__main__":
    main()
