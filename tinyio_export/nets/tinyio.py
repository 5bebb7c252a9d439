"""The TinyIO network (training or deploy form) built from a TinyIOConfig."""
from __future__ import annotations

import torch
from torch import nn

from .blocks import DPAA, LIOB, RepBlock
from .config import TinyIOConfig
from .head import head_for


class TinyIO(nn.Module):
    """stem RepBlock -> MaxPool -> stages of LIOBs -> end RepBlock -> FCOutputModule.

    Input (B, 6, window) [gyro xyz, accel xyz]; output (B, 2) velocity. `deploy=True` builds the
    fused, BatchNorm-free form that `tinyio_export.reparameterize` produces, so deploy checkpoints load.
    """

    def __init__(self, config: TinyIOConfig | None = None, *, deploy: bool = False) -> None:
        super().__init__()
        self.config = config = config or TinyIOConfig()
        self.deploy = deploy
        self.stem = RepBlock(config.in_channels, config.stem_width, 1, identity_bn=config.identity_bn, deploy=deploy)
        self.pool = nn.MaxPool1d(3, 2, 1) if config.stem_pool else nn.Identity()
        stages = []
        c_in = config.stem_width
        for width, depth, stride in zip(config.stage_widths, config.stage_depths, config.stage_strides):
            blocks = []
            for i in range(depth):
                rep = RepBlock(c_in, width, stride if i == 0 else 1, identity_bn=config.identity_bn, deploy=deploy)
                attn = DPAA(width, config.dpaa_reduction, config.dpaa_kernel) if config.use_dpaa else nn.Identity()
                blocks.append(LIOB(rep, attn))
                c_in = width
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.Sequential(*stages)
        self.end = RepBlock(c_in, config.end_width, 1, identity_bn=config.identity_bn, deploy=deploy)
        self.head = head_for(config, config.end_width, deploy=deploy)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pool(self.stem(x))
        x = self.end(self.stages(x))
        return self.head(x)
