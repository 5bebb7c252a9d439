"""Architecture configs: every number of a layout is a field, so other layouts load too.

Configs are plain dataclasses of JSON types; they are stored inside every checkpoint we write.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Iterable, Union

from ..limits import MAX_WINDOW

# Bounds checked before a model is built (a config is data from a file). Generous against every published
# inertial-odometry layout (widths <= 1024, depths <= 23, windows <= 400 samples); what they stop is a
# config that would allocate gigabytes or build millions of modules before its weights are even compared.
MAX_WIDTH = 16384  # channels of any layer
MAX_DEPTH = 256  # blocks per stage / group
MAX_STAGES = 16


def _check_int(name: str, value: Any, low: int, high: int) -> int:
    """`value` as an int in [low, high], else ValueError naming the field (bools and non-integers refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or value != int(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not low <= int(value) <= high:
        raise ValueError(f"{name} = {int(value)} is out of bounds [{low}, {high}]")
    return int(value)


def _check_ints(name: str, values: Iterable[Any], low: int, high: int) -> tuple[int, ...]:
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise ValueError(f"{name} must be a list of integers, got {values!r}")
    values = tuple(values)
    if not 1 <= len(values) <= MAX_STAGES:
        raise ValueError(f"{name} must have 1 to {MAX_STAGES} entries, got {len(values)}")
    return tuple(_check_int(f"{name}[{i}]", v, low, high) for i, v in enumerate(values))


def _check_dropout(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value < 1.0:
        raise ValueError(f"head_dropout must be a number in [0, 1), got {value!r}")
    return float(value)


def _check_common(config: Any) -> None:
    """The fields every layout shares: channels, window, head; the head must see at least one sample."""
    for name, low, high in (("in_channels", 1, MAX_WIDTH), ("window", 2, MAX_WINDOW), ("out_dim", 1, MAX_WIDTH),
                            ("head_transition", 1, MAX_WIDTH), ("head_fc", 1, MAX_WIDTH)):
        object.__setattr__(config, name, _check_int(name, getattr(config, name), low, high))
    object.__setattr__(config, "head_dropout", _check_dropout(config.head_dropout))
    if config.head_in_dim < 1:
        raise ValueError(f"window = {config.window} is too short for this layout (no sample reaches the head)")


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
        for name, low, high in (("stage_widths", 1, MAX_WIDTH), ("stage_depths", 1, MAX_DEPTH),
                                ("stage_strides", 1, 8)):
            object.__setattr__(self, name, _check_ints(name, getattr(self, name), low, high))
        if not (len(self.stage_widths) == len(self.stage_depths) == len(self.stage_strides)):
            raise ValueError("stage_widths, stage_depths and stage_strides must have the same length")
        for name, low, high in (("stem_width", 1, MAX_WIDTH), ("end_width", 1, MAX_WIDTH),
                                ("dpaa_reduction", 1, MAX_WIDTH), ("dpaa_kernel", 1, 255)):
            object.__setattr__(self, name, _check_int(name, getattr(self, name), low, high))
        for name in ("stem_pool", "identity_bn", "use_dpaa"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.use_dpaa and self.dpaa_kernel % 2 == 0:
            raise ValueError(f"dpaa_kernel must be odd, got {self.dpaa_kernel}")
        _check_common(self)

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
        object.__setattr__(self, "group_sizes", _check_ints("group_sizes", self.group_sizes, 1, MAX_DEPTH))
        object.__setattr__(self, "base_width", _check_int("base_width", self.base_width, 1, MAX_WIDTH))
        object.__setattr__(self, "kernel_size", _check_int("kernel_size", self.kernel_size, 1, 255))
        if self.base_width * 2 ** (len(self.group_sizes) - 1) > MAX_WIDTH:
            raise ValueError(f"base_width {self.base_width} doubled over {len(self.group_sizes)} groups exceeds "
                             f"{MAX_WIDTH} channels")
        _check_common(self)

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
    if not isinstance(arch, str) or arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    cls = ARCHS[arch]
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {arch} config fields: {', '.join(unknown)}")
    return cls(**data)


def config_to_json(config: ModelConfig) -> str:
    return json.dumps(config_to_dict(config), sort_keys=True)
