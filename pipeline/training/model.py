"""The verifier network: a small ResNet over the stacked, aligned BEV views of a hypothesis.

SALVe uses a ResNet-152 on 224 px views; a CPU at hundreds of hypotheses per
second affords a few tens of MFLOPs, so this is a ResNet-18-shaped network with
fewer, narrower stages on 64 px views. Output: (n, 2) logits, class 1 = match.

With ``geometry_features`` > 0 the network takes a second input, the hypothesis's
geometric features (``pipeline.verifiers.inputs.geometry_inputs``): a small MLP embeds them and the
embedding joins the pooled image features before the last layer, so layout evidence
(a wall through the other room, two rooms overlapping) and texture evidence are weighed
together, by one trained layer.
"""

from __future__ import annotations

import torch
from torch import nn


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class VerifierNet(nn.Module):
    def __init__(
        self,
        in_channels: int,
        widths: list[int],
        blocks: list[int],
        dropout: float = 0.2,
        geometry_features: int = 0,
        geometry_hidden: int = 32,
    ):
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 3, 2, 1, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
        )
        layers = []
        c_in = widths[0]
        for stage, (width, count) in enumerate(zip(widths, blocks, strict=True)):
            for k in range(count):
                stride = 2 if stage > 0 and k == 0 else 1
                layers.append(BasicBlock(c_in, width, stride))
                c_in = width
        self.body = nn.Sequential(*layers)
        self.geometry: nn.Module | None = None
        if geometry_features:
            self.geometry = nn.Sequential(
                nn.Linear(geometry_features, geometry_hidden),
                nn.ReLU(inplace=True),
                nn.Linear(geometry_hidden, geometry_hidden),
                nn.ReLU(inplace=True),
            )
            c_in += geometry_hidden
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(c_in, 2))

    def forward(self, x: torch.Tensor, geometry: torch.Tensor | None = None) -> torch.Tensor:
        pooled = self.body(self.stem(x)).mean(dim=(2, 3))
        if self.geometry is not None:
            pooled = torch.cat([pooled, self.geometry(geometry)], dim=1)
        return self.head(pooled)


def input_channels(channels: list[str]) -> int:
    return sum(1 if "mask" in c else 3 for c in channels)


def build(config: dict) -> VerifierNet:
    spec, model = config["input"], config["model"]
    return VerifierNet(
        input_channels(spec["channels"]),
        list(model["widths"]),
        list(model["blocks"]),
        float(model.get("dropout", 0.2)),
        geometry_features(spec),
        int(model.get("geometry_hidden", 32)),
    )


def geometry_features(spec: dict) -> int:
    """Width of the geometry input the input spec asks for (0: images only)."""
    return len(spec["geometry"]["features"]) if "geometry" in spec else 0


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def flops_per_sample(
    net: nn.Module, in_channels: int, size: int, geometry_features: int = 0
) -> int:
    """Multiply-adds x 2 of the convolutions and linear layers for one input."""
    total = 0

    def conv_hook(module: nn.Conv2d, _inputs, output: torch.Tensor) -> None:
        nonlocal total
        k = module.kernel_size[0] * module.kernel_size[1] * module.in_channels // module.groups
        total += 2 * k * output.numel()

    def linear_hook(module: nn.Linear, _inputs, output: torch.Tensor) -> None:
        nonlocal total
        total += 2 * module.in_features * output.numel()

    handles = []
    for module in net.modules():
        if isinstance(module, nn.Conv2d):
            handles.append(module.register_forward_hook(conv_hook))
        elif isinstance(module, nn.Linear):
            handles.append(module.register_forward_hook(linear_hook))
    was_training = net.training
    net.eval()
    with torch.no_grad():
        geometry = torch.zeros(1, geometry_features) if geometry_features else None
        net(torch.zeros(1, in_channels, size, size), geometry)
    net.train(was_training)
    for handle in handles:
        handle.remove()
    return total
