#!/usr/bin/env bash
# The whole robosuite recipe in miniature (about two minutes): two expert demos, a few
# training steps, `serve`, and one short closed-loop episode through openpi-client; then
# Ctrl-C (SIGINT) must stop the server with exit status 0.
#   examples/mimicgen_policy/robosuite/smoke.sh PYTHON MIMICGEN_POLICY_BINARY
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
py="$1"
bin="$2"
tmp="$(mktemp -d)"
trap 'kill "$server" 2>/dev/null || true; rm -rf "$tmp"' EXIT
export MUJOCO_GL=egl

"$py" "$here/generate.py" --task stack --demos 2 --image-size 40 --output "$tmp/demos.hdf5"
"$bin" inspect "$tmp/demos.hdf5" | tee "$tmp/inspect.txt"
grep -q "actions: \[7\] float64 (Absolute7)" "$tmp/inspect.txt"
"$bin" train --dataset "$tmp/demos.hdf5" --steps 4 --batch-size 4 --out "$tmp/run" --quiet
grep -q "trained on $tmp/demos.hdf5 (Stack)" "$tmp/run/summary.md"
grep -q "closed-loop evaluation | none ran" "$tmp/run/summary.md"

port="$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
"$bin" serve "$tmp/run" --port "$port" &
server=$!
for _ in $(seq 100); do
  curl -fs "http://127.0.0.1:$port/healthz" >/dev/null 2>&1 && break
  sleep 0.2
done
curl -fs "http://127.0.0.1:$port/healthz"
"$py" "$here/evaluate.py" --port "$port" --episodes 1 --max-steps 24 --out "$tmp/eval"
"$py" -c "import json, sys; s = json.load(open(sys.argv[1])); assert s['episodes'] == 1 and s['policy_calls'] == 3 and s['successes'] == 0 and s['grasped'] == 0, s" "$tmp/eval/summary.json"
test -s "$tmp/eval/rollout.gif"
test -s "$tmp/eval/failure.gif"  # 24 steps are too few to stack

kill -INT "$server"
wait "$server"
echo "robosuite smoke run: passed"
