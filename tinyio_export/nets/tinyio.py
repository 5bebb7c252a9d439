"""The TinyIO network (training or deploy form) built from a TinyIOConfig."""
from __future__ import annotations

import re
from typing import Any, Callable, Iterable

import torch
from torch import nn

from .config import TinyIOConfig
from .dpaa import DPAA
from .head import head_for
from .repblock import RepBlock


class LIOB(nn.Module):
    """Lightweight Inertial Odometry Block: RepBlock, then DPAA (or nothing when DPAA is ablated)."""

    def __init__(self, rep: RepBlock, attn: nn.Module) -> None:
        super().__init__()
        self.rep = rep
        self.attn = attn

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.attn(self.rep(x))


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


ShapeOf = Callable[[str, int], tuple]  # (state_dict key, ndim) -> the tensor's shape; raises if missing or wrong


def tinyio_layout(keys: Iterable[str], shape_of: ShapeOf) -> tuple[dict[str, Any], str, int]:
    """TinyIOConfig fields (all but the window), the form ('train' or 'deploy') and the head's input length of a
    TinyIO state_dict, from its key names and tensor shapes. Strides are not visible in shapes: the paper's (the
    first block of each stage strides by 2) are assumed."""
    keys = list(keys)
    form = "deploy" if f"stem.{RepBlock.kernel_key('deploy')}" in keys else "train"
    kernel = RepBlock.kernel_key(form)
    blocks: dict[int, set[int]] = {}
    for key in keys:
        if m := re.match(r"stages\.(\d+)\.(\d+)\.", key):
            blocks.setdefault(int(m[1]), set()).add(int(m[2]))
    stages = sorted(blocks)
    if not stages:
        raise KeyError("missing tensors stages.*")
    widths = tuple(shape_of(f"stages.{s}.0.rep.{kernel}", 3)[0] for s in stages)
    stem = shape_of(f"stem.{kernel}", 3)
    first_attention = "stages.0.0.attn."
    use_dpaa = f"{first_attention}fc1.weight" in keys
    fields: dict[str, Any] = dict(
        in_channels=stem[1], stem_width=stem[0], stage_widths=widths,
        stage_depths=tuple(len(blocks[s]) for s in stages), stage_strides=(2,) * len(stages),
        end_width=shape_of(f"end.{kernel}", 3)[0], use_dpaa=use_dpaa,
        identity_bn=any(k.endswith(RepBlock.IDENTITY_BN_KEY) for k in keys),
        head_transition=shape_of("head.transition.0.weight", 3)[0], head_fc=shape_of("head.fc.0.weight", 2)[0],
        out_dim=shape_of("head.fc.6.weight", 2)[0],
    )
    if use_dpaa:
        settings = DPAA.settings_from_state_dict(shape_of, first_attention, widths[0])
        if "reduction" in settings:
            fields["dpaa_reduction"] = settings["reduction"]
        fields["dpaa_kernel"] = settings["kernel_size"]
    return fields, form, shape_of("head.fc.0.weight", 2)[1] // fields["head_transition"]
