"""Reference for ConditionalUnet1d: Diffusion Policy's ConditionalUnet1D (model/diffusion/
conditional_unet1d.py and conv1d_components.py, re-typed here without einops), random init with perturbed GroupNorm affines,
small dims. Writes conditional_unet1d.safetensors (the state_dict with its original keys) and
conditional_unet1d.txt (`output v0 v1 ...` for the inputs below).
Run: pip install torch safetensors; python conditional_unet1d.py
"""
import math
import os

import torch
from safetensors.torch import save_file
from torch import nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        half_dim = self.dim // 2
        emb = math.log(10000) / (half_dim - 1)
        emb = torch.exp(torch.arange(half_dim, device=x.device) * -emb)
        emb = x[:, None] * emb[None, :]
        return torch.cat((emb.sin(), emb.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, inp, out, k, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(inp, out, k, padding=k // 2), nn.GroupNorm(n_groups, out), nn.Mish())

    def forward(self, x):
        return self.block(x)


class Unsqueeze(nn.Module):
    def forward(self, x):
        return x.unsqueeze(-1)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, cin, cout, cond_dim, k=3, n_groups=8, cond_predict_scale=False):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, k, n_groups), Conv1dBlock(cout, cout, k, n_groups)])
        cc = cout * 2 if cond_predict_scale else cout
        self.cond_predict_scale = cond_predict_scale
        self.out_channels = cout
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, cc), Unsqueeze())
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond)
        if self.cond_predict_scale:
            embed = embed.reshape(embed.shape[0], 2, self.out_channels, 1)
            out = embed[:, 0, ...] * out + embed[:, 1, ...]
        else:
            out = out + embed
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim, global_cond_dim, dsed, down_dims, k, n_groups, cps):
        super().__init__()
        all_dims = [input_dim] + list(down_dims)
        start_dim = down_dims[0]
        self.diffusion_step_encoder = nn.Sequential(SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed))
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList([ConditionalResidualBlock1D(mid, mid, cond_dim, k, n_groups, cps),
                                          ConditionalResidualBlock1D(mid, mid, cond_dim, k, n_groups, cps)])
        self.down_modules = nn.ModuleList([])
        for ind, (a, b) in enumerate(in_out):
            is_last = ind >= (len(in_out) - 1)
            self.down_modules.append(nn.ModuleList([
                ConditionalResidualBlock1D(a, b, cond_dim, k, n_groups, cps),
                ConditionalResidualBlock1D(b, b, cond_dim, k, n_groups, cps),
                Downsample1d(b) if not is_last else nn.Identity()]))
        self.up_modules = nn.ModuleList([])
        for ind, (a, b) in enumerate(reversed(in_out[1:])):
            is_last = ind >= (len(in_out) - 1)
            self.up_modules.append(nn.ModuleList([
                ConditionalResidualBlock1D(b * 2, a, cond_dim, k, n_groups, cps),
                ConditionalResidualBlock1D(a, a, cond_dim, k, n_groups, cps),
                Upsample1d(a) if not is_last else nn.Identity()]))
        self.final_conv = nn.Sequential(Conv1dBlock(start_dim, start_dim, k, n_groups), nn.Conv1d(start_dim, input_dim, 1))

    def forward(self, sample, timestep, global_cond):
        x = sample.permute(0, 2, 1)
        g = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        h = []
        for resnet, resnet2, downsample in self.down_modules:
            x = resnet2(resnet(x, g), g)
            h.append(x)
            x = downsample(x)
        for m in self.mid_modules:
            x = m(x, g)
        for resnet, resnet2, upsample in self.up_modules:
            x = torch.cat((x, h.pop()), dim=1)
            x = upsample(resnet2(resnet(x, g), g))
        return self.final_conv(x).permute(0, 2, 1)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


def pattern(shape, seed):
    n = math.prod(shape)
    return torch.tensor([math.sin(0.29 * i + seed) for i in range(n)]).float().reshape(shape)


def main():
    torch.manual_seed(0)
    m = ConditionalUnet1D(input_dim=4, global_cond_dim=6, dsed=8, down_dims=[8, 16, 32], k=5, n_groups=4, cps=True).eval()
    with torch.no_grad():  # perturbed GroupNorm affines, so a wrong mapping of them shows
        for mod in m.modules():
            if isinstance(mod, nn.GroupNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.3, 0.3)
    sample, cond = pattern((2, 8, 4), 1.0), pattern((2, 6), 2.0)
    t = torch.tensor([3.0, 71.0])
    with torch.no_grad():
        y = m(sample, t, cond)
    here = os.path.dirname(os.path.abspath(__file__))
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, os.path.join(here, "conditional_unet1d.safetensors"))
    with open(os.path.join(here, "conditional_unet1d.txt"), "w") as f:
        f.write("output " + " ".join(repr(float(v)) for v in y.reshape(-1)) + "\n")
    print(len(m.state_dict()), "tensors;", sum(p.numel() for p in m.parameters()), "parameters")


if __name__ == "__main__":
    main()
