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
- Rezoom: each decoded position is refined from the stride-4 and stride-8 maps sampled around
  it (`Rezoom`), as TensorBox (Stewart et al.'s released code) does.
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

    def __init__(self, in_channels: int = 3, features: int = 96) -> None:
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

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Cell features and the fine maps (stride 4 and 8) the rezoom step samples."""
        x4 = self.stem(image)
        x8 = self.stride8(x4)
        x32 = self.stride32(self.stride16(x8))
        fine = space_to_depth(self.fine(x8), 4)
        return self.fuse(torch.cat([x32, fine], dim=1)), [x4, x8]


class Rezoom(nn.Module):
    """Refines each predicted tip from the fine feature maps around it (TensorBox's "rezoom",
    the refinement stage of Stewart et al.'s released detector).

    The stride-4 and stride-8 maps are sampled bilinearly on a ``grid`` x ``grid`` lattice
    ``spacing_px`` apart (at 640x480) centred on the coarse position; an MLP turns the samples
    and the coarse confidence logit into corrections of the logit and of the position (cell
    units). A second, close look decides what a cell-level feature cannot: a thread's free end
    from the end where it enters the tissue. The coarse outputs are not differentiated through.
    """

    def __init__(self, map_channels: tuple[int, ...] = (32, 32), reduced: int = 12, grid: int = 5, spacing_px: float = 3.0,
                 hidden: int = 64) -> None:
        super().__init__()
        # 1x1 reductions first: the MLP runs for every step of every cell
        self.reduce = nn.ModuleList(nn.Conv2d(c, reduced, 1) for c in map_channels)
        channels = reduced * len(map_channels)
        ticks = (torch.arange(grid, dtype=torch.float32) - (grid - 1) / 2) * spacing_px
        self.reach_px = float(ticks[-1]) + spacing_px
        gy, gx = torch.meshgrid(ticks, ticks, indexing="ij")
        self.register_buffer("lattice", torch.stack([gx, gy], dim=-1).reshape(1, 1, grid * grid, 2))
        self.mlp = nn.Sequential(nn.Linear(channels * grid * grid + 1, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 3))
        with torch.no_grad():
            self.mlp[-1].weight.zero_()
            self.mlp[-1].bias.zero_()

    def forward(self, maps: list[torch.Tensor], points_px: torch.Tensor, logits: torch.Tensor,
                image_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """maps: [(B, C_i, H_i, W_i)], points_px (B, P, 2) at the input's pixels and their
        logits (B, P) → logit corrections (B, P) and position corrections (B, P, 2)."""
        b, p = points_px.shape[:2]
        samples = points_px.detach()[:, :, None, :] + self.lattice  # (B, P, S, 2)
        scale = torch.tensor([2.0 / image_size[0], 2.0 / image_size[1]], dtype=samples.dtype)
        grid = (samples + 0.5) * scale - 1.0  # align_corners=False: -1 and 1 are the image's outer edges
        feats = torch.cat([nn.functional.grid_sample(reduce(m), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
                           for reduce, m in zip(self.reduce, maps)], dim=1)  # (B, C, P, S)
        feats = feats.permute(0, 2, 1, 3).reshape(b, p, -1)
        out = self.mlp(torch.cat([feats, logits.detach()[:, :, None]], dim=2))
        # a correction beyond the sampled lattice would be a guess: bounded to its reach
        reach = self.reach_px
        return out[:, :, 0], reach * torch.tanh(out[:, :, 1:] / reach) / CELL_PX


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
    """Encoder + decoder + rezoom: (B, C, H, W) → refined logits (B, K, H/32, W/32), refined
    offsets (B, K, H/32, W/32, 2), then the decoder's own (coarse) logits and offsets, offsets in
    cell units from each cell's centre. The model's input is 640x480; training also uses crops."""

    def __init__(self, in_channels: int = 3, features: int = 96, hidden: int = 64, steps: int = 3) -> None:
        super().__init__()
        self.config = {"in_channels": in_channels, "features": features, "hidden": hidden, "steps": steps}
        self.encoder = TipEncoder(in_channels, features)
        self.decoder = TipDecoder(features, hidden, steps)
        self.rezoom = Rezoom((32, 32))

    @property
    def steps(self) -> int:
        return self.decoder.steps

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        feats, maps = self.encoder(image)
        b, f, rows, cols = feats.shape
        cells = feats.permute(0, 2, 3, 1).reshape(b * rows * cols, f)
        logits, coarse = self.decoder(cells)
        k = logits.shape[1]
        logits = logits.reshape(b, rows, cols, k).permute(0, 3, 1, 2)
        coarse = coarse.reshape(b, rows, cols, k, 2).permute(0, 3, 1, 2, 4)
        centres = cell_centres((rows, cols))
        points = ((coarse + centres) * CELL_PX - 0.5).reshape(b, k * rows * cols, 2)
        dlogit, delta = self.rezoom(maps, points, logits.reshape(b, k * rows * cols), (image.shape[3], image.shape[2]))
        refined = logits + dlogit.reshape(b, k, rows, cols)
        return refined, coarse + delta.reshape(b, k, rows, cols, 2), logits, coarse


def cell_centres(grid: tuple[int, int] = GRID_SHAPE) -> torch.Tensor:
    """(rows, cols, 2) the (x, y) of each cell's centre in cell units (col + 0.5, row + 0.5)."""
    rows, cols = grid
    y, x = torch.meshgrid(torch.arange(rows, dtype=torch.float32), torch.arange(cols, dtype=torch.float32), indexing="ij")
    return torch.stack([x, y], dim=-1) + 0.5


class ExportedTipNet(nn.Module):
    """What the ONNX file holds: confidences in [0, 1] and positions in 640x480 pixels."""

    def __init__(self, net: TipNet) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("centres", cell_centres())

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits, offsets, _, _ = self.net(image)
        return torch.sigmoid(logits), (offsets + self.centres) * CELL_PX - 0.5



class TipPatchNet(nn.Module):
    """The refiner's CNN (`suturekit.plugins.detectors.refiner`): a full-resolution patch
    (B, C, 64, 64) → the logit that the free end lies at its centre (B,) and the tip's offset
    from the centre in pixels (B, 2), bounded to ``reach_px``.

    The first layer keeps full resolution: what tells the free end from the end entering the
    tissue is a tail one or two pixels wide."""

    def __init__(self, in_channels: int = 3, reach_px: float = 24.0) -> None:
        super().__init__()
        self.config = {"in_channels": in_channels, "reach_px": reach_px}
        self.reach_px = float(reach_px)
        self.features = nn.Sequential(
            conv_block(in_channels, 16),  # 64 x 64
            conv_block(16, 32, 2),  # 32
            conv_block(32, 48, 2), conv_block(48, 48),  # 16
            conv_block(48, 96, 2),  # 8
            conv_block(96, 128, 2),  # 4
        )
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(128 * 16, 128), nn.ReLU(inplace=True), nn.Linear(128, 3))

    def forward(self, patch: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(self.features(patch))
        return out[:, 0], self.reach_px * torch.tanh(out[:, 1:] / self.reach_px)
