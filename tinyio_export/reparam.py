"""Reparameterization: fuse every RepBlock into one k3 conv and fold every BatchNorm away.

The math (docs/architecture.md): a conv W followed by BN(gamma, beta, mu, var, eps) equals one conv with
W' = W * gamma / sqrt(var + eps) and b' = beta - mu * gamma / sqrt(var + eps) (torch.nn.utils.fusion).
A RepBlock's k1 branch is a k3 kernel that is zero but at its centre, and its identity term is the
k3 kernel with 1 at the centre of channel i -> i; the three fused kernels and biases add up.
"""
from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval, fuse_conv_bn_weights

from .nets.blocks import RepBlock

_CONVS = (nn.Conv1d, nn.Conv2d)
_BATCHNORMS = (nn.BatchNorm1d, nn.BatchNorm2d)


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


def fuse_repblock(block: RepBlock) -> RepBlock:
    """A new deploy-form RepBlock computing what `block` computes in eval mode."""
    k3 = block.conv3.conv.weight
    branches = [
        _fused_branch(k3, block.conv3.bn),
        _fused_branch(F.pad(block.conv1.conv.weight, (1, 1)), block.conv1.bn),
    ]
    if block.identity is not None:
        bn = block.identity if isinstance(block.identity, _BATCHNORMS) else None
        branches.append(_fused_branch(identity_kernel(block.c_in, 3, k3), bn))
    fused = RepBlock(block.c_in, block.c_out, block.stride, deploy=True).to(device=k3.device, dtype=k3.dtype)
    with torch.no_grad():
        fused.fused.weight.copy_(sum(w for w, _ in branches))
        fused.fused.bias.copy_(sum(b for _, b in branches))
    return fused.eval()


def fold_batchnorms(module: nn.Module) -> nn.Module:
    """Fold, in place, each BatchNorm that directly follows a conv among its parent's children.

    Relies on the children being registered in the order the forward pass runs them, which holds for
    every network in `tinyio_export.nets` (and RoNIN's). The BN slot becomes an Identity, so key names
    match the networks built with `deploy=True`.
    """
    for parent in module.modules():
        children = list(parent.named_children())
        for (conv_name, conv), (bn_name, bn) in zip(children, children[1:]):
            if isinstance(conv, _CONVS) and isinstance(bn, _BATCHNORMS) and bn.num_features == conv.out_channels:
                setattr(parent, conv_name, fuse_conv_bn_eval(conv, bn))
                setattr(parent, bn_name, nn.Identity())
    return module


def _replace_submodule(root: nn.Module, name: str, new: nn.Module) -> None:
    parent_name, _, child = name.rpartition(".")
    setattr(root.get_submodule(parent_name) if parent_name else root, child, new)


def reparameterize(model: nn.Module) -> nn.Module:
    """Return the deploy form of `model` (eval mode, same dtype and device); the input is untouched.

    Every RepBlock becomes one k3 conv with bias and every BatchNorm folds into the conv before it; the
    result holds no BatchNorm and no multi-branch block. A model in train mode is refused: its BN
    would use batch statistics, which no fused conv can reproduce.
    """
    if model.training:
        raise ValueError("reparameterize() needs a model in eval mode; call model.eval() first")
    deploy = copy.deepcopy(model)
    for name, module in list(deploy.named_modules()):
        if isinstance(module, RepBlock) and not module.is_fused:
            _replace_submodule(deploy, name, fuse_repblock(module))
    fold_batchnorms(deploy)
    left = [name for name, m in deploy.named_modules() if isinstance(m, _BATCHNORMS)]
    if left:
        raise ValueError(f"BatchNorm layers that follow no conv cannot be folded: {', '.join(left)}")
    if hasattr(deploy, "deploy"):
        deploy.deploy = True
    return deploy.eval()


def is_deploy_form(model: nn.Module) -> bool:
    """True when the model holds no BatchNorm and no unfused RepBlock."""
    return not any(
        isinstance(m, _BATCHNORMS) or (isinstance(m, RepBlock) and not m.is_fused) for m in model.modules()
    )
