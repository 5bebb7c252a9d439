"""Network definitions: TinyIO (training and deploy form), R-ResNet, and the shared RoNIN head.

Each block owns its whole story in its file: the module, its `reparameterize()` (when it has a deploy form), its
export forms and its checkpoint key names (`repblock`, `dpaa`; plain layers' other forms in `layers`)."""
from __future__ import annotations

from torch import nn

from .config import ARCHS, ModelConfig, RResNetConfig, TinyIOConfig, config_from_dict, config_to_dict
from .dpaa import DPAA
from .head import FCOutputModule
from .repblock import RepBlock
from .rresnet import RResNet
from .tinyio import LIOB, TinyIO


def build_model(config: ModelConfig, *, deploy: bool = False) -> nn.Module:
    """The network for a config, in training form or (deploy=True) in fused, BatchNorm-free form."""
    if isinstance(config, TinyIOConfig):
        return TinyIO(config, deploy=deploy)
    if isinstance(config, RResNetConfig):
        return RResNet(config, deploy=deploy)
    raise TypeError(f"not a model config: {type(config).__name__}")


def default_config(arch: str) -> ModelConfig:
    """The paper's layout for an architecture name ('tinyio' or 'r-resnet')."""
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    return ARCHS[arch]()


__all__ = [
    "DPAA", "LIOB", "RepBlock", "FCOutputModule", "TinyIO", "RResNet", "TinyIOConfig", "RResNetConfig",
    "ModelConfig", "build_model", "default_config", "config_from_dict", "config_to_dict",
]
