"""The layout network (PyTorch, training only): a panorama in, per-column room geometry out.

HorizonNet's idea with a network small enough for a 2-core CPU: a 2D convolution
stack halves the image height stage by stage (the width once), the remaining rows
of features are flattened into one feature vector per image column, dilated 1D
convolutions that wrap around the 360-degree seam give every column the whole
panorama's context, and a head upsamples to the input's column count.

Per output column (channels of ``outputs``, in order of :data:`OUTPUTS`): the floor
boundary row and its Laplace scale (the model's own uncertainty), the ceiling boundary
row, a wall-wall corner logit, and logits of none / door / window / opening. Rows are
normalised (0 top, 1 bottom). The input is RGB in [0, 1]; normalisation is inside.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

OUTPUTS = (
    "floor_v",
    "floor_log_scale",
    "ceiling_v",
    "corner_logit",
    "none_logit",
    "door_logit",
    "window_logit",
    "opening_logit",
)
MEAN = (0.55, 0.52, 0.48)
STD = (0.25, 0.25, 0.25)


def _wrap_width(x: torch.Tensor, pad: int) -> torch.Tensor:
    """Pad the last axis circularly (the panorama's seam), by slicing so ONNX export is plain."""
    return torch.cat([x[..., -pad:], x, x[..., :pad]], dim=-1)


class WrapConv2d(nn.Module):
    """3x3 convolution, zero padding in height and wrap-around padding in width, BN, ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: tuple[int, int]):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=(1, 0), bias=False)
        self.bn = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(_wrap_width(x, 1))))


class Stage(nn.Module):
    """A strided convolution followed by a residual one."""

    def __init__(self, c_in: int, c_out: int, stride: tuple[int, int]):
        super().__init__()
        self.down = WrapConv2d(c_in, c_out, stride)
        self.conv = nn.Conv2d(c_out, c_out, 3, padding=(1, 0), bias=False)
        self.bn = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return F.relu(x + self.bn(self.conv(_wrap_width(x, 1))))


class ColumnBlock(nn.Module):
    """Residual dilated 1D convolution over columns, wrapping around the seam."""

    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.dilation = dilation
        self.conv = nn.Conv1d(channels, channels, 3, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm1d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn(self.conv(_wrap_width(x, self.dilation))))


class LayoutNet(nn.Module):
    def __init__(
        self,
        widths: list[int],
        column_channels: int,
        column_blocks: int,
        input_height: int = 128,
    ):
        super().__init__()
        strides = [(2, 2)] + [(2, 1)] * (len(widths) - 1)
        stages, c_in = [], 3
        for width, stride in zip(widths, strides, strict=True):
            stages.append(Stage(c_in, width, stride))
            c_in = width
        self.stages = nn.Sequential(*stages)
        rows = input_height // 2 ** len(widths)
        self.squeeze = nn.Sequential(
            nn.Conv1d(widths[-1] * rows, column_channels, 1, bias=False),
            nn.BatchNorm1d(column_channels),
            nn.ReLU(),
        )
        self.columns = nn.Sequential(
            *[ColumnBlock(column_channels, 2 ** (k % 5)) for k in range(column_blocks)]
        )
        self.head = nn.Sequential(
            nn.Conv1d(column_channels, column_channels // 2, 3, padding=0),
            nn.ReLU(),
            nn.Conv1d(column_channels // 2, len(OUTPUTS), 1),
        )
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1] -> (B, len(OUTPUTS), W)."""
        x = self.stages((image - self.mean) / self.std)
        b, c, h, w = x.shape
        x = self.columns(self.squeeze(x.reshape(b, c * h, w)))
        x = torch.repeat_interleave(x, 2, dim=2)  # back to the input's columns
        out = self.head(_wrap_width(x, 1))
        floor = torch.sigmoid(out[:, 0:1])
        scale = out[:, 1:2].clamp(-9.0, 0.0)
        ceiling = torch.sigmoid(out[:, 2:3])
        return torch.cat([floor, scale, ceiling, out[:, 3:]], dim=1)


def build(model: dict, input_height: int) -> LayoutNet:
    return LayoutNet(
        list(model["widths"]),
        int(model["column_channels"]),
        int(model["column_blocks"]),
        input_height,
    )
