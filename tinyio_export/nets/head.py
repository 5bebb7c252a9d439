"""RoNIN's FCOutputModule, the velocity head shared by TinyIO and R-ResNet."""
from __future__ import annotations

import torch
from torch import nn


class FCOutputModule(nn.Module):
    """1x1 transition conv + BN, flatten, then a 3-layer MLP (RoNIN's module and key names).

    In deploy form the BN is folded: the transition conv carries a bias and the BN slot is an Identity,
    so `transition.0` keeps its key name in both forms.
    """

    def __init__(
        self,
        in_planes: int,
        num_outputs: int,
        *,
        trans_planes: int,
        fc_dim: int,
        in_dim: int,
        dropout: float,
        deploy: bool = False,
    ) -> None:
        super().__init__()
        self.transition = nn.Sequential(
            nn.Conv1d(in_planes, trans_planes, kernel_size=1, bias=deploy),
            nn.Identity() if deploy else nn.BatchNorm1d(trans_planes),
        )
        self.fc = nn.Sequential(
            nn.Linear(trans_planes * in_dim, fc_dim),
            nn.ReLU(True),
            nn.Dropout(dropout),
            nn.Linear(fc_dim, fc_dim),
            nn.ReLU(True),
            nn.Dropout(dropout),
            nn.Linear(fc_dim, num_outputs),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.transition(x)
        return self.fc(x.flatten(1))


def head_for(config, in_planes: int, *, deploy: bool) -> FCOutputModule:
    """The head a TinyIOConfig or RResNetConfig describes, on `in_planes` channels of length head_in_dim."""
    return FCOutputModule(
        in_planes, config.out_dim, trans_planes=config.head_transition, fc_dim=config.head_fc,
        in_dim=config.head_in_dim, dropout=config.head_dropout, deploy=deploy,
    )
