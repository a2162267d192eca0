# PyTorch's 3x3 stride-1 convolutions (padding 1, no bias) at the layer shapes of the
# `conv_kernels` bench, in eval mode on 2 threads: median milliseconds per shape as JSON.
import json, time, torch
import torch.nn.functional as F

torch.manual_seed(0)
torch.set_num_threads(2)
SHAPES = {
    "paper_b1_72px_64ch": (1, 64, 72, 72),
    "paper_b1_36px_128ch": (1, 128, 36, 36),
    "paper_b1_18px_256ch": (1, 256, 18, 18),
    "paper_b1_9px_512ch": (1, 512, 9, 9),
    "fa8_19px_64ch": (8, 64, 19, 19),
    "fa8_10px_128ch": (8, 128, 10, 10),
    "fa8_5px_256ch": (8, 256, 5, 5),
    "fa8_3px_512ch": (8, 512, 3, 3),
}


def median_ms(fn, reps=30, warm=3):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return ts[len(ts) // 2] * 1e3


out = {}
with torch.no_grad():
    for name, (b, c, h, w) in SHAPES.items():
        x, k = torch.randn(b, c, h, w), torch.randn(c, c, 3, 3)
        out[name] = round(median_ms(lambda: F.conv2d(x, k, padding=1)), 3)
print(json.dumps(out))
