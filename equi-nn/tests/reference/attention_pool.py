"""Reference values for AttentionPool2d (CLIP's definition, re-typed here: model.py of
openai/CLIP), random weights, fixed input. Writes attention_pool.txt: `name v0 v1 ...`.
Linear weights are written in PyTorch's [out, in] layout. Run: pip install torch; python attention_pool.py
"""
import os

import torch
import torch.nn.functional as F
from torch import nn


class AttentionPool2d(nn.Module):
    def __init__(self, spacial_dim, embed_dim, num_heads, output_dim=None):
        super().__init__()
        self.positional_embedding = nn.Parameter(torch.randn(spacial_dim ** 2 + 1, embed_dim) / embed_dim ** 0.5)
        self.k_proj = nn.Linear(embed_dim, embed_dim)
        self.q_proj = nn.Linear(embed_dim, embed_dim)
        self.v_proj = nn.Linear(embed_dim, embed_dim)
        self.c_proj = nn.Linear(embed_dim, output_dim or embed_dim)
        self.num_heads = num_heads

    def forward(self, x):
        x = x.flatten(start_dim=2).permute(2, 0, 1)
        x = torch.cat([x.mean(dim=0, keepdim=True), x], dim=0)
        x = x + self.positional_embedding[:, None, :].to(x.dtype)
        x, _ = F.multi_head_attention_forward(
            query=x[:1], key=x, value=x, embed_dim_to_check=x.shape[-1], num_heads=self.num_heads,
            q_proj_weight=self.q_proj.weight, k_proj_weight=self.k_proj.weight, v_proj_weight=self.v_proj.weight,
            in_proj_weight=None, in_proj_bias=torch.cat([self.q_proj.bias, self.k_proj.bias, self.v_proj.bias]),
            bias_k=None, bias_v=None, add_zero_attn=False, dropout_p=0, out_proj_weight=self.c_proj.weight,
            out_proj_bias=self.c_proj.bias, use_separate_proj_weight=True, training=self.training, need_weights=False)
        return x.squeeze(0)


def main():
    torch.manual_seed(0)
    m = AttentionPool2d(3, 16, 4, 8).eval()
    x = torch.randn(2, 16, 3, 3)
    with torch.no_grad():
        y = m(x)
    lines = []
    put = lambda n, t: lines.append(n + " " + " ".join(repr(float(v)) for v in t.detach().reshape(-1)))
    for name, p in m.named_parameters():
        put(name, p)
    put("input", x)
    put("output", y)
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "attention_pool.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
