"""Architecture configs: every number of a layout is a field, so other layouts load too.

Configs are plain dataclasses of JSON types; they are stored inside every checkpoint we write.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Union


@dataclass(frozen=True)
class TinyIOConfig:
    """TinyIO layout. The defaults are the reconstruction in docs/architecture.md."""

    in_channels: int = 6
    window: int = 200
    out_dim: int = 2
    stem_width: int = 48
    stem_pool: bool = True  # MaxPool1d(3, 2, 1) after the stem
    stage_widths: tuple[int, ...] = (48, 96, 192)
    stage_depths: tuple[int, ...] = (1, 3, 13)
    stage_strides: tuple[int, ...] = (2, 2, 2)  # stride of the first block of each stage
    end_width: int = 512
    # The paper's identity term is plain X; RepVGG puts a BatchNorm on it. Both fuse the same way.
    identity_bn: bool = False
    use_dpaa: bool = True
    dpaa_reduction: int = 32
    dpaa_kernel: int = 7
    head_transition: int = 128
    head_fc: int = 512
    head_dropout: float = 0.5
    arch: str = field(default="tinyio", init=False)

    def __post_init__(self) -> None:
        for name in ("stage_widths", "stage_depths", "stage_strides"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        if not (len(self.stage_widths) == len(self.stage_depths) == len(self.stage_strides)):
            raise ValueError("stage_widths, stage_depths and stage_strides must have the same length")
        if any(d < 1 for d in self.stage_depths):
            raise ValueError("every stage needs at least one block")

    @property
    def head_in_dim(self) -> int:
        """Sequence length reaching the head (13 for the default layout)."""
        length = self.window
        if self.stem_pool:
            length = (length + 2 * 1 - 3) // 2 + 1
        for stride in self.stage_strides:
            length = (length + 2 * 1 - 3) // stride + 1
        return length


@dataclass(frozen=True)
class RResNetConfig:
    """RoNIN's ResNet1D-18 with the FCOutputModule head (the paper's R-ResNet)."""

    in_channels: int = 6
    window: int = 200
    out_dim: int = 2
    base_width: int = 64
    group_sizes: tuple[int, ...] = (2, 2, 2, 2)
    kernel_size: int = 3
    head_transition: int = 128
    head_fc: int = 512
    head_dropout: float = 0.5
    arch: str = field(default="r-resnet", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "group_sizes", tuple(int(v) for v in self.group_sizes))

    @property
    def widths(self) -> tuple[int, ...]:
        return tuple(self.base_width * 2**i for i in range(len(self.group_sizes)))

    @property
    def strides(self) -> tuple[int, ...]:
        return (1,) + (2,) * (len(self.group_sizes) - 1)

    @property
    def head_in_dim(self) -> int:
        length = (self.window + 2 * 3 - 7) // 2 + 1  # input conv k7 s2 p3
        length = (length + 2 - 3) // 2 + 1  # max pool 3/2/1
        for stride in self.strides:
            length = (length + 2 * (self.kernel_size // 2) - self.kernel_size) // stride + 1
        return length


ModelConfig = Union[TinyIOConfig, RResNetConfig]
ARCHS: dict[str, type] = {"tinyio": TinyIOConfig, "r-resnet": RResNetConfig}


def config_to_dict(config: ModelConfig) -> dict[str, Any]:
    """A JSON-serialisable dict (tuples become lists) that includes the `arch` key."""
    data = dataclasses.asdict(config)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}


def config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Rebuild a config; unknown keys are an error so that typos do not pass silently."""
    data = dict(data)
    arch = data.pop("arch", "tinyio")
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    cls = ARCHS[arch]
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {arch} config fields: {', '.join(unknown)}")
    return cls(**data)


def config_to_json(config: ModelConfig) -> str:
    return json.dumps(config_to_dict(config), sort_keys=True)
