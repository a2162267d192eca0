"""Drives `mimicgen_policy serve` with the unmodified openpi-client from PyPI.

Run by tests/serve.rs (the_real_openpi_client_drives_the_server) against a server it started;
it checks the metadata, bad requests (each answered with an error naming the key, the next
good request still served), openpi's control messages and two clients at once, and writes
every observation, seed and returned action chunk to --out for the Rust side to compare with
the in-process policy.
"""

import argparse
import json
import threading

import numpy as np
from openpi_client import msgpack_numpy
from openpi_client.websocket_client_policy import WebsocketClientPolicy


def observation(meta, rng):
    obs = {}
    for key, spec in meta["observation"].items():
        shape = tuple(spec["shape"])
        if spec["dtype"] == "uint8":
            obs[key] = rng.integers(0, 256, size=shape, dtype=np.uint8)
        else:
            obs[key] = rng.normal(size=shape)
    q = obs["robot0_eef_quat"]
    obs["robot0_eef_quat"] = q / np.linalg.norm(q)
    return obs


def record(requests, what, obs, seed, reply, concurrent=False):
    actions = reply["actions"]
    assert actions.dtype == np.float32, actions.dtype
    requests.append(
        {
            "what": what,
            "obs": {k: v.reshape(-1).tolist() for k, v in obs.items()},
            "seed": seed,
            "actions": actions.reshape(-1).tolist(),
            "concurrent": concurrent,
        }
    )


def expect_error(client, obs, *needles):
    try:
        client.infer(obs)
    except RuntimeError as e:
        message = str(e)
        for n in needles:
            assert n in message, f"{message!r} should name {n!r}"
        return
    raise AssertionError(f"no error for a request that should name {needles}")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    client = WebsocketClientPolicy(host="127.0.0.1", port=a.port)
    meta = client.get_server_metadata()
    n_action = meta["n_action_steps"]
    assert meta["action"]["shape"] == [n_action, 7], meta["action"]
    assert meta["action"]["frame"] == "world"
    assert meta["episode_start_key"] == "__episode_start__"
    image = "robot0_eye_in_hand_image"
    size = meta["observation"][image]["shape"]
    rng = np.random.default_rng(0)
    requests = []

    obs = observation(meta, rng)
    reply = client.infer({**obs, "__noise_seed__": 7, "__episode_start__": True})
    assert reply["actions"].shape == (n_action, 7), reply["actions"].shape
    assert reply["server_timing"]["infer_ms"] > 0
    record(requests, "first request", obs, 7, reply)

    bad = dict(obs)
    del bad["robot0_eef_pos"]
    expect_error(client, bad, "robot0_eef_pos", "[3]")
    expect_error(client, {**obs, image: obs[image][:-1]}, image, str(size))
    expect_error(client, {**obs, image: obs[image].astype(np.float32)}, image, "uint8")
    nan = obs["robot0_gripper_qpos"].copy()
    nan[0] = np.nan
    expect_error(client, {**obs, "robot0_gripper_qpos": nan}, "robot0_gripper_qpos", "not finite")
    again = client.infer({**obs, "__noise_seed__": 7})
    assert np.array_equal(again["actions"], reply["actions"]), "served again after bad requests"
    record(requests, "after bad requests", obs, 7, again)

    # openpi's control messages, sent through the client's own socket and packer.
    for word in ("episode_start", "episode_end"):
        client._ws.send(client._packer.pack({"__ctrl__": word}))
        ack = msgpack_numpy.unpackb(client._ws.recv())
        assert ack == {"__ack__": word}, ack

    # Two clients at once.
    results = {}

    def drive(k):
        c = WebsocketClientPolicy(host="127.0.0.1", port=a.port)
        o = observation(meta, np.random.default_rng(100 + k))
        results[k] = [(o, c.infer({**o, "__noise_seed__": 30 + k})) for _ in range(3)]

    threads = [threading.Thread(target=drive, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(2):
        for o, r in results[k]:
            record(requests, f"concurrent client {k}", o, 30 + k, r, concurrent=True)

    with open(a.out, "w") as f:
        json.dump({"metadata": meta, "requests": requests}, f)
    print(f"openpi-client: {len(requests)} requests checked")


if __name__ == "__main__":
    main()
