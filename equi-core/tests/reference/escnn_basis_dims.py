"""Reference kernel-basis dimensions from e2cnn (same basis defaults as escnn).

Writes escnn_basis_dims.csv: group,rep_in,rep_out,kernel_size,dim.
Run: pip install torch "numpy<2" e2cnn; python escnn_basis_dims.py
e2cnn 0.2.3 predates torch 2's rule that index masks be boolean; `patch_e2cnn` below turns the
one uint8 mask in its basis expansion into a bool mask (no numerical change) before importing.
Representation names: trivial, regular, irrep_F_K (escnn's irrep (F, K); F = 0 for C_N),
sum = trivial + the last irrep of the group.
"""
import csv
import os
import warnings

warnings.filterwarnings("ignore")


def patch_e2cnn():
    import importlib.util

    spec = importlib.util.find_spec("e2cnn")
    path = os.path.join(os.path.dirname(spec.origin), "nn/modules/r2_conv/basisexpansion_singleblock.py")
    src = open(path).read()
    for old, new in [("mask = mask.astype(np.uint8)", "mask = mask.astype(bool)"),
                     ("full_mask[mask] = norms.to(torch.uint8)", "full_mask[mask] = norms")]:
        src = src.replace(old, new)
    open(path, "w").write(src)


patch_e2cnn()
from e2cnn import gspaces, nn  # noqa: E402
from e2cnn.group import directsum  # noqa: E402


def reps(gs, dihedral, flip_only=False):
    g = gs.fibergroup
    out = {"trivial": g.trivial_representation, "regular": g.regular_representation}
    irreps = []
    for irr in g.irreps.values():
        if flip_only:  # e2cnn models D1 as the flip group C2: its irrep 1 is D1's (1, 0).
            f, k = irr.attributes["frequency"], 0
        elif dihedral:
            f, k = irr.attributes["flip_frequency"], irr.attributes["frequency"]
        else:
            f, k = 0, irr.attributes["frequency"]
        out[f"irrep_{f}_{k}"] = irr
        irreps.append((k, f, irr))
    last = max(irreps, key=lambda t: (t[0], t[1]))[2]
    out["sum"] = directsum([g.trivial_representation, last], name="sum")
    return out


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    # e2cnn has no Rot2dOnR2(1) / FlipRot2dOnR2(1): C1 is TrivialOnR2, D1 is Flip2dOnR2.
    groups = [("C1", gspaces.TrivialOnR2(), False, False)]
    groups += [(f"C{n}", gspaces.Rot2dOnR2(n), False, False) for n in (2, 3, 4, 8, 16)]
    groups += [("D1", gspaces.Flip2dOnR2(), True, True)]
    groups += [(f"D{n}", gspaces.FlipRot2dOnR2(n), True, False) for n in (2, 4, 8)]
    for name, gs, dihedral, flip_only in groups:
        rs = reps(gs, dihedral, flip_only)
        for a, ra in rs.items():
            for b, rb in rs.items():
                for k in (1, 3, 5, 7):
                    try:
                        conv = nn.R2Conv(nn.FieldType(gs, [ra]), nn.FieldType(gs, [rb]), k,
                                         initialize=False)
                        dim = conv.basisexpansion.dimension()
                    except Exception as e:
                        # Only an empty basis may fail; anything else is a bug to surface.
                        if "EmptyBasis" not in type(e).__name__ and "is empty" not in str(e):
                            raise
                        dim = 0
                    rows.append((name, a, b, k, dim))
        print(name, "done", flush=True)
    with open(os.path.join(here, "escnn_basis_dims.csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["group", "rep_in", "rep_out", "kernel_size", "dim"])
        w.writerows(rows)


if __name__ == "__main__":
    main()
