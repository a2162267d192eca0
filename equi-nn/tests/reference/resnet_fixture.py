"""A torchvision-layout ResNet fixture: random weights, non-trivial BatchNorm statistics.

The architecture is torchvision's ResNet with BasicBlocks, re-typed here with a `width`
parameter so the fixture stays small (width 8, one block per stage, 10 classes); the state_dict
keys are exactly torchvision's. Writes:
- resnet_fixture.pth (torch.save(model.state_dict())), and three broken variants:
  _missing (layer4.0.conv2.weight removed), _extra (an unexpected key), _shape (conv1 resized);
- resnet_fixture.txt: `trunk ...` and `logits ...` for the input `pattern()` in eval mode.
Run: pip install torch; python resnet_fixture.py
"""
import math
import os

import torch
from torch import nn


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + idt)


class ResNet(nn.Module):
    def __init__(self, width=8, blocks=(1, 1, 1, 1), num_classes=10):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        c = width
        for i, n in enumerate(blocks):
            cout = width << i
            layers = []
            for j in range(n):
                layers.append(BasicBlock(c, cout, (1 if i == 0 else 2) if j == 0 else 1))
                c = cout
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(c, num_classes)

    def trunk(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x):
        return self.fc(torch.flatten(self.avgpool(self.trunk(x)), 1))


def pattern():
    n = 2 * 3 * 76 * 76
    return torch.tensor([math.sin(0.013 * i) + 0.5 * math.cos(0.0071 * i + 1.0) for i in range(n)]).float().reshape(2, 3, 76, 76)


def main():
    torch.manual_seed(0)
    m = ResNet()
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.2, 0.2)
                mod.running_mean.uniform_(-0.3, 0.3)
                mod.running_var.uniform_(0.5, 2.0)
    m.eval()
    x = pattern()
    with torch.no_grad():
        trunk, logits = m.trunk(x), m(x)
    here = os.path.dirname(os.path.abspath(__file__))
    sd = m.state_dict()
    torch.save(sd, os.path.join(here, "resnet_fixture.pth"))
    missing = dict(sd)
    del missing["layer4.0.conv2.weight"]
    torch.save(missing, os.path.join(here, "resnet_fixture_missing.pth"))
    extra = dict(sd)
    extra["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(extra, os.path.join(here, "resnet_fixture_extra.pth"))
    shape = dict(sd)
    shape["conv1.weight"] = torch.zeros(8, 3, 5, 5)
    torch.save(shape, os.path.join(here, "resnet_fixture_shape.pth"))
    with open(os.path.join(here, "resnet_fixture.txt"), "w") as f:
        for name, t in (("trunk", trunk), ("logits", logits)):
            f.write(name + " " + " ".join(repr(float(v)) for v in t.reshape(-1)) + "\n")
    print("trunk", tuple(trunk.shape), "logits", tuple(logits.shape))


if __name__ == "__main__":
    main()
