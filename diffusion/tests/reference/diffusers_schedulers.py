"""Reference vectors from diffusers' DDPMScheduler and DDIMScheduler.

Writes diffusers_schedulers.txt: one vector per line, `name v0 v1 ...` (float64 text).
Run: pip install torch diffusers; python diffusers_schedulers.py
Inputs are deterministic (sin/cos patterns), so the Rust test rebuilds them without RNG.
"""
import os

import numpy as np
import torch
from diffusers import DDIMScheduler, DDPMScheduler

T = 100
SHAPE = (2, 4, 3)  # [batch, horizon, action dim]


def pattern(seed):
    n = np.prod(SHAPE)
    i = np.arange(n, dtype=np.float64)
    return torch.tensor(np.sin(0.37 * i + seed) * 1.3 + 0.2 * np.cos(1.7 * i * seed + 0.1)).float().reshape(SHAPE)


def main():
    lines = []

    def put(name, values):
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        lines.append(name + " " + " ".join(repr(float(v)) for v in values))

    x0, noise, model_out, sample, var_noise = (pattern(s) for s in (1.0, 2.0, 3.0, 4.0, 5.0))
    for schedule in ("linear", "scaled_linear", "squaredcos_cap_v2"):
        s = DDPMScheduler(num_train_timesteps=T, beta_schedule=schedule)
        put(f"{schedule}.betas", s.betas)
        put(f"{schedule}.alphas_cumprod", s.alphas_cumprod)
        ts = torch.tensor([3, 77])
        put(f"{schedule}.add_noise", s.add_noise(x0, noise, ts))
        for pred in ("epsilon", "sample"):
            for clip in (True, False):
                ddpm = DDPMScheduler(num_train_timesteps=T, beta_schedule=schedule, prediction_type=pred,
                                     clip_sample=clip, variance_type="fixed_small")
                ddpm.set_timesteps(T)
                for t in (99, 50, 1, 0):
                    # diffusers draws the step noise itself: draw it with a known generator,
                    # re-draw the same values here, and store the mean and std separately.
                    prev_t = ddpm.previous_timestep(t)
                    var = ddpm._get_variance(t) if t > 0 else torch.tensor(0.0)
                    drawn = ddpm.step(model_out, t, sample, generator=torch.Generator().manual_seed(7))
                    g = torch.Generator().manual_seed(7)
                    eps = torch.randn(SHAPE, generator=g) if t > 0 else torch.zeros(SHAPE)
                    mean = drawn.prev_sample - var.sqrt() * eps
                    tag = f"{schedule}.ddpm.{pred}.{'clip' if clip else 'noclip'}.t{t}"
                    put(tag + ".mean", mean)
                    put(tag + ".std", [float(var.sqrt())])
                    put(tag + ".x0", drawn.pred_original_sample)
                    put(tag + ".prev_t", [int(prev_t)])
        for set_one in (True, False):
            for offset in (0, 1):
                for pred in ("epsilon", "sample"):
                    ddim = DDIMScheduler(num_train_timesteps=T, beta_schedule=schedule, prediction_type=pred,
                                         set_alpha_to_one=set_one, steps_offset=offset, clip_sample=True)
                    ddim.set_timesteps(10)
                    tag = f"{schedule}.ddim.{pred}.one{int(set_one)}.off{offset}"
                    put(tag + ".timesteps", ddim.timesteps)
                    for t in (int(ddim.timesteps[0]), int(ddim.timesteps[5]), int(ddim.timesteps[-1])):
                        for eta in (0.0, 1.0):
                            out = ddim.step(model_out, t, sample, eta=eta, variance_noise=var_noise)
                            put(f"{tag}.t{t}.eta{int(eta)}.prev", out.prev_sample)
                            put(f"{tag}.t{t}.eta{int(eta)}.x0", out.pred_original_sample)
    # Longer schedules, compared bit for bit: torch's float32 linspace (the linear betas) rounds
    # unlike an f64 linspace cast to float32 in about a third of 1000 values.
    for schedule in ("linear", "scaled_linear", "squaredcos_cap_v2"):
        for steps in (1, 2, 7, 1000, 1001):
            s = DDPMScheduler(num_train_timesteps=steps, beta_schedule=schedule)
            put(f"{schedule}.T{steps}.betas", s.betas)
            put(f"{schedule}.T{steps}.alphas_cumprod", s.alphas_cumprod)
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "diffusers_schedulers.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print(len(lines), "vectors")


if __name__ == "__main__":
    main()
