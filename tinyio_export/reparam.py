"""Reparameterization: one generic walker that knows no block types.

Every module that has a `reparameterize()` and is not yet fused (`is_fused` False, as a training-form
`nets.repblock.RepBlock`) is replaced by what that method returns; then every BatchNorm that follows a conv
folds into it (torch.nn.utils.fusion). The math of a block's fusion lives with the block.
"""
from __future__ import annotations

import copy

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

_CONVS = (nn.Conv1d, nn.Conv2d)
_BATCHNORMS = (nn.BatchNorm1d, nn.BatchNorm2d)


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


def _fusable(module: nn.Module) -> bool:
    """A block with a deploy form of its own that is still in training form."""
    return callable(getattr(module, "reparameterize", None)) and getattr(module, "is_fused", True) is False


def _replace_submodule(root: nn.Module, name: str, new: nn.Module) -> None:
    parent_name, _, child = name.rpartition(".")
    setattr(root.get_submodule(parent_name) if parent_name else root, child, new)


def reparameterize(model: nn.Module) -> nn.Module:
    """Return the deploy form of `model` (eval mode, same dtype and device); the input is untouched.

    Every block with a deploy form becomes it (a RepBlock: one k3 conv with bias) and every BatchNorm folds
    into the conv before it; the result holds no BatchNorm and no multi-branch block. A model in train mode is
    refused: its BN would use batch statistics, which no fused conv can reproduce.
    """
    if model.training:
        raise ValueError("reparameterize() needs a model in eval mode; call model.eval() first")
    deploy = copy.deepcopy(model)
    for name, module in list(deploy.named_modules()):
        if _fusable(module):
            _replace_submodule(deploy, name, module.reparameterize())
    fold_batchnorms(deploy)
    left = [name for name, m in deploy.named_modules() if isinstance(m, _BATCHNORMS)]
    if left:
        raise ValueError(f"BatchNorm layers that follow no conv cannot be folded: {', '.join(left)}")
    if hasattr(deploy, "deploy"):
        deploy.deploy = True
    return deploy.eval()


def is_deploy_form(model: nn.Module) -> bool:
    """True when the model holds no BatchNorm and no block still in training form."""
    return not any(isinstance(m, _BATCHNORMS) or _fusable(m) for m in model.modules())
