"""RepBlock: the reparameterizable RepVGG block in 1-D, its fusion into one conv, its forms and checkpoint keys."""
from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_weights


def conv_bn(c_in: int, c_out: int, kernel_size: int, stride: int, padding: int) -> nn.Sequential:
    """A bias-free Conv1d followed by BatchNorm1d, as one branch of a RepBlock."""
    return nn.Sequential(
        OrderedDict(
            conv=nn.Conv1d(c_in, c_out, kernel_size, stride, padding, bias=False),
            bn=nn.BatchNorm1d(c_out),
        )
    )


def _fused_branch(weight: torch.Tensor, bn: nn.Module | None) -> tuple[torch.Tensor, torch.Tensor]:
    if bn is None:  # a plain identity term: the kernel as it is, no bias
        return weight, torch.zeros(weight.shape[0], dtype=weight.dtype, device=weight.device)
    w, b = fuse_conv_bn_weights(weight, None, bn.running_mean, bn.running_var, bn.eps, bn.weight, bn.bias)
    return w.detach(), b.detach()


def identity_kernel(channels: int, kernel_size: int, like: torch.Tensor) -> torch.Tensor:
    """The (C, C, k) kernel of the identity map: 1 at the centre tap of channel i -> i."""
    kernel = torch.zeros(channels, channels, kernel_size, dtype=like.dtype, device=like.device)
    kernel[torch.arange(channels), torch.arange(channels), kernel_size // 2] = 1
    return kernel


class RepBlock(nn.Module):
    """RepVGG block in 1-D: ReLU(BN(conv_k3 x) + BN(conv_k1 x) + x) in training form.

    The identity term exists only when c_in == c_out and stride == 1; it is plain x (the paper's
    X + phi(X) + psi(X)) or, with `identity_bn=True`, BN(x) as in RepVGG. In deploy form the three
    branches are one k3 conv with bias (`fused`): `reparameterize()` makes it, `tinyio_export.reparam` calls it.

    Export forms: its forward uses rank-agnostic ops only, so the block with its leaves in 2-D
    (`layers.conv2d_from_conv1d`, ...) computes the same on [B, C, 1, L] (`PLANAR`).
    Checkpoint keys: the k3 kernel is `fused.weight` in deploy form, `conv3.conv.weight` in training form
    (`kernel_key`); an identity BN shows as `identity.running_var`.
    """

    PLANAR = True  # its 2-D twin computes the same on [B, C, 1, L] (export.cpu_form)
    IDENTITY_BN_KEY = "identity.running_var"

    @staticmethod
    def kernel_key(form: str) -> str:
        """The state_dict key (below the block's prefix) of the k3 kernel in `form` ('train' or 'deploy')."""
        return "fused.weight" if form == "deploy" else "conv3.conv.weight"

    def __init__(
        self, c_in: int, c_out: int, stride: int = 1, *, identity_bn: bool = False, deploy: bool = False
    ) -> None:
        super().__init__()
        self.c_in, self.c_out, self.stride = c_in, c_out, stride
        self.act = nn.ReLU()
        if deploy:
            self.fused = nn.Conv1d(c_in, c_out, 3, stride, 1, bias=True)
        else:
            self.conv3 = conv_bn(c_in, c_out, 3, stride, 1)
            self.conv1 = conv_bn(c_in, c_out, 1, stride, 0)
            if not self.has_identity:
                self.identity = None
            else:
                self.identity = nn.BatchNorm1d(c_in) if identity_bn else nn.Identity()

    @property
    def has_identity(self) -> bool:
        return self.c_in == self.c_out and self.stride == 1

    @property
    def is_fused(self) -> bool:
        return hasattr(self, "fused")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.is_fused:
            return self.act(self.fused(x))
        y = self.conv3(x) + self.conv1(x)
        if self.identity is not None:
            y = y + self.identity(x)
        return self.act(y)

    def reparameterize(self) -> RepBlock:
        """A new deploy-form RepBlock computing what this block computes in eval mode.

        The math (docs/architecture.md): a conv W followed by BN equals one conv with W' = W * gamma / sqrt(var +
        eps) and b' = beta - mu * gamma / sqrt(var + eps) (torch.nn.utils.fusion); the k1 branch is a k3 kernel
        that is zero but at its centre, the identity term the k3 kernel with 1 at the centre of channel i -> i;
        the three fused kernels and biases add up.
        """
        k3 = self.conv3.conv.weight
        branches = [
            _fused_branch(k3, self.conv3.bn),
            _fused_branch(F.pad(self.conv1.conv.weight, (1, 1)), self.conv1.bn),
        ]
        if self.identity is not None:
            bn = self.identity if isinstance(self.identity, (nn.BatchNorm1d, nn.BatchNorm2d)) else None
            branches.append(_fused_branch(identity_kernel(self.c_in, 3, k3), bn))
        fused = RepBlock(self.c_in, self.c_out, self.stride, deploy=True).to(device=k3.device, dtype=k3.dtype)
        with torch.no_grad():
            fused.fused.weight.copy_(sum(w for w, _ in branches))
            fused.fused.bias.copy_(sum(b for _, b in branches))
        return fused.eval()
