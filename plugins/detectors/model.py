"""The torch model of the learned tip detector (Section II, after Stewart et al. 2016).

Imported only to train and export (the ``[train]`` extra); the plugin runs the exported ONNX
graph (`suturekit.plugins.detectors.lstm`).

- Encoder: a small CNN (a 4x4 patch embedding, then 3x3 convolutions with BatchNorm and ReLU,
  32-96 channels) on the standardised 640x480 image, strided down to the 20x15 grid of 32 px cells. The paper uses an
  ImageNet CNN; a thread's tip needs far less, and this one trains from scratch on a CPU. A
  stride-8 branch is folded into each cell (space-to-depth), so a cell's feature still knows
  where inside the cell things are (the tip's position is regressed to a pixel).
- Decoder: per cell an LSTM that emits up to K boxes in falling confidence, each step fed the
  cell's feature and the previous step's output (confidence and position), so a box already
  given is not given again (Section II-A). A step's output is a confidence logit and the tip's
  offset from the cell centre in cell units (32 px at 640x480).
"""
from __future__ import annotations

import torch
from torch import nn

from .lstm import CELL_PX, GRID_SHAPE


def conv_block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def space_to_depth(x: torch.Tensor, block: int) -> torch.Tensor:
    """(B, C, H, W) → (B, C*block², H/block, W/block), each output cell stacking its block's
    pixels (reshape and permute only, so it exports to any ONNX runtime)."""
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // block, block, w // block, block)
    return x.permute(0, 1, 3, 5, 2, 4).reshape(b, c * block * block, h // block, w // block)


class TipEncoder(nn.Module):
    """(B, C, 480, 640) standardised image → (B, features, 15, 20) cell features."""

    def __init__(self, in_channels: int = 1, features: int = 96) -> None:
        super().__init__()
        # Stride 4 at once: a learned 4x4 patch embedding (two strided 3x3 layers at full size
        # cost four times as much on a CPU and gain nothing for a thread a few pixels wide).
        self.stem = nn.Sequential(nn.Conv2d(in_channels, 32, 4, stride=4, bias=False), nn.BatchNorm2d(32), nn.ReLU(inplace=True))
        self.stride8 = nn.Sequential(conv_block(32, 32, 2), conv_block(32, 32))
        self.stride16 = nn.Sequential(conv_block(32, 64, 2), conv_block(64, 64))
        self.stride32 = nn.Sequential(conv_block(64, 64, 2), conv_block(64, 64, dilation=2))
        self.fine = nn.Sequential(nn.Conv2d(32, 8, 1, bias=False), nn.BatchNorm2d(8), nn.ReLU(inplace=True))
        self.fuse = nn.Sequential(
            nn.Conv2d(64 + 8 * 16, features, 1, bias=False), nn.BatchNorm2d(features), nn.ReLU(inplace=True),
            conv_block(features, features),
        )

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x8 = self.stride8(self.stem(image))
        x32 = self.stride32(self.stride16(x8))
        fine = space_to_depth(self.fine(x8), 4)
        return self.fuse(torch.cat([x32, fine], dim=1))


class TipDecoder(nn.Module):
    """Per cell, K LSTM steps; step k's input is the cell feature and step k-1's output."""

    def __init__(self, features: int = 96, hidden: int = 64, steps: int = 3, prior: float = 0.02) -> None:
        super().__init__()
        self.steps = steps
        self.hidden = hidden
        self.init_state = nn.Linear(features, hidden)
        self.lstm = nn.LSTMCell(features + 3, hidden)
        self.head = nn.Linear(hidden + features, 3)  # confidence logit, dx, dy
        with torch.no_grad():
            self.head.weight.mul_(0.1)
            self.head.bias.zero_()
            self.head.bias[0] = float(torch.logit(torch.tensor(prior)))  # few cells hold a tip

    def forward(self, cells: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, features) → logits (N, K) and offsets (N, K, 2)."""
        h = torch.tanh(self.init_state(cells))
        c = torch.zeros_like(h)
        previous = torch.zeros_like(cells[:, :3])
        logits, offsets = [], []
        for _ in range(self.steps):
            h, c = self.lstm(torch.cat([cells, previous], dim=1), (h, c))
            out = self.head(torch.cat([h, cells], dim=1))
            logits.append(out[:, 0])
            offsets.append(out[:, 1:])
            previous = torch.cat([torch.sigmoid(out[:, :1]), out[:, 1:]], dim=1)
        return torch.stack(logits, dim=1), torch.stack(offsets, dim=1)


class TipNet(nn.Module):
    """Encoder + decoder: (B, C, 480, 640) → logits (B, K, 15, 20), offsets (B, K, 15, 20, 2)."""

    def __init__(self, in_channels: int = 1, features: int = 96, hidden: int = 64, steps: int = 3) -> None:
        super().__init__()
        self.config = {"in_channels": in_channels, "features": features, "hidden": hidden, "steps": steps}
        self.encoder = TipEncoder(in_channels, features)
        self.decoder = TipDecoder(features, hidden, steps)

    @property
    def steps(self) -> int:
        return self.decoder.steps

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.encoder(image)
        b, f, rows, cols = feats.shape
        cells = feats.permute(0, 2, 3, 1).reshape(b * rows * cols, f)
        logits, offsets = self.decoder(cells)
        k = logits.shape[1]
        logits = logits.reshape(b, rows, cols, k).permute(0, 3, 1, 2)
        offsets = offsets.reshape(b, rows, cols, k, 2).permute(0, 3, 1, 2, 4)
        return logits, offsets


def cell_centres() -> torch.Tensor:
    """(15, 20, 2) the (x, y) of each cell's centre in cell units (col + 0.5, row + 0.5)."""
    rows, cols = GRID_SHAPE
    y, x = torch.meshgrid(torch.arange(rows, dtype=torch.float32), torch.arange(cols, dtype=torch.float32), indexing="ij")
    return torch.stack([x, y], dim=-1) + 0.5


def offsets_to_pixels(offsets: torch.Tensor) -> torch.Tensor:
    """Offsets (..., 15, 20, 2) in cell units from each cell's centre → (x, y) at 640x480
    (pixel centres at integers: a cell's centre sits at 32 * (col + 0.5) - 0.5)."""
    return (offsets + cell_centres().to(offsets)) * CELL_PX - 0.5


class ExportedTipNet(nn.Module):
    """What the ONNX file holds: confidences in [0, 1] and positions in 640x480 pixels."""

    def __init__(self, net: TipNet) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("centres", cell_centres())

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits, offsets = self.net(image)
        return torch.sigmoid(logits), (offsets + self.centres) * CELL_PX - 0.5

