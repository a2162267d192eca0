"""The peer's paper-size chunk (policy_chunk.py of EQUI_PEER_SCRIPTS) at batches 1, 8 and 50.

    python policy_chunk_batches.py PEER_SCRIPTS/policy_chunk.py

Runs the peer script as it is, with its `batch` argument (batch 1 and 50), then times its own
`chunk` function at batch 8 with its own `med`, and prints the peer's JSON object with
`ddim16_b8_s` added.
"""

import contextlib
import io
import json
import sys

path = sys.argv[1]
sys.argv = [path, "batch"]
scope = {"__name__": "__main__", "__file__": path}
printed = io.StringIO()
with open(path) as f, contextlib.redirect_stdout(printed):
    exec(compile(f.read(), path, "exec"), scope)
out = json.loads(printed.getvalue().strip().splitlines()[-1])
out["ddim16_b8_s"] = round(scope["med"](lambda: scope["chunk"](scope["ddim"], 16, 8), 1), 3)
print(json.dumps(out))
