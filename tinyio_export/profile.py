"""Params, FLOPs and peak memory of a torch model, in the paper's (thop's) conventions.

FLOPs (thop-style): Conv/Linear multiply-accumulates without bias, BatchNorm 4 per output element,
DPAA's temporal avg/max pools (kernel + 1) per output element as thop counts AdaptiveAvg/MaxPool1d,
everything else (ReLU, MaxPool1d, dropout, sigmoid, elementwise add/mul, the channel mean/max, softmax) 0.
MACs: Conv/Linear multiply-accumulates only. Peak memory: bytes of parameters and buffers plus the peak
of live activation bytes over a batch-1 forward (liveness over the torch.fx graph), in MB (2**20 bytes).
See docs/profiling.md.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch
from torch import fx, nn
from torch.fx.passes.shape_prop import ShapeProp

MB = float(2**20)
_CONVS = (nn.Conv1d, nn.Conv2d)
_BATCHNORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
# Ops whose output shares its input's storage (no new activation bytes).
_VIEW_FUNCTIONS = {torch.flatten, torch.reshape, torch.squeeze, torch.unsqueeze}
_VIEW_METHODS = {"view", "reshape", "flatten", "squeeze", "unsqueeze", "expand", "contiguous"}


@dataclass(frozen=True)
class Profile:
    """Figures of one model form."""

    params: int
    flops: int  # thop-style
    macs: int  # conv + linear multiply-accumulates
    peak_memory_mb: float
    param_bytes: int
    activation_peak_bytes: int

    def as_dict(self) -> dict:
        return asdict(self)


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_flops(model: nn.Module, example: torch.Tensor) -> tuple[int, int]:
    """(thop-style FLOPs, MACs) of one forward pass on `example`, counted with forward hooks."""
    totals = {"flops": 0, "macs": 0}

    def hook(module: nn.Module, inputs: tuple, output: torch.Tensor) -> None:
        if isinstance(module, _CONVS):
            kernel = module.weight[0].numel()  # (c_in / groups) * prod(kernel)
            macs = output.numel() * kernel
        elif isinstance(module, nn.Linear):
            macs = output.numel() * module.in_features
        elif isinstance(module, _BATCHNORMS):
            totals["flops"] += 4 * output.numel()
            return
        elif hasattr(module, "thop_flops"):  # a module that says what thop counts for it (nets.dpaa.TemporalPool)
            totals["flops"] += module.thop_flops(inputs, output)
            return
        else:
            return
        totals["flops"] += macs
        totals["macs"] += macs

    handles = [m.register_forward_hook(hook) for m in model.modules()
               if isinstance(m, (*_CONVS, nn.Linear, *_BATCHNORMS)) or hasattr(m, "thop_flops")]
    try:
        with torch.no_grad():
            model(example)
    finally:
        for handle in handles:
            handle.remove()
    return totals["flops"], totals["macs"]


def _is_view(node: fx.Node, modules: dict[str, nn.Module]) -> bool:
    if node.op == "call_function":
        return node.target in _VIEW_FUNCTIONS
    if node.op == "call_method":
        return node.target in _VIEW_METHODS
    if node.op == "call_module":
        module = modules[node.target]
        return isinstance(module, (nn.Identity, nn.Dropout, nn.Flatten)) or bool(getattr(module, "inplace", False))
    return False


def activation_peak_bytes(model: nn.Module, example: torch.Tensor) -> int:
    """Peak of live activation bytes during a forward pass, by liveness over the fx graph.

    A tensor is live from the node that makes it to the last node that reads it (the graph input from
    the start); views and in-place ops add no bytes but keep their base alive. Parameters are not
    counted here (they are in the parameter bytes).
    """
    graph_module = fx.symbolic_trace(model)
    with torch.no_grad():
        ShapeProp(graph_module).propagate(example)
    modules = dict(graph_module.named_modules())
    nodes = list(graph_module.graph.nodes)
    index = {node: i for i, node in enumerate(nodes)}
    root: dict[fx.Node, fx.Node] = {}
    size: dict[fx.Node, int] = {}
    last_use: dict[fx.Node, int] = {}
    for node in nodes:
        meta = node.meta.get("tensor_meta")
        if node.op in ("get_attr", "output") or meta is None or not hasattr(meta, "shape"):
            continue
        if _is_view(node, modules) and node.args and isinstance(node.args[0], fx.Node) and node.args[0] in root:
            root[node] = root[node.args[0]]
        else:
            root[node] = node
            size[node] = meta.shape.numel() * torch.empty((), dtype=meta.dtype).element_size()
        base = root[node]
        last_use[base] = max(last_use.get(base, index[node]), max((index[u] for u in node.users), default=index[node]))
    peak = 0
    for step in range(len(nodes)):
        live = sum(size[n] for n in size if index[n] <= step <= last_use[n])
        peak = max(peak, live)
    return peak


def profile_model(model: nn.Module, input_shape: Sequence[int] | None = None) -> Profile:
    """Params, FLOPs, MACs and peak memory of `model` on a batch-1 float32 input on CPU."""
    config = getattr(model, "config", None)
    if input_shape is None:
        input_shape = (1, config.in_channels, config.window)
    was_training = model.training
    model.eval()
    try:
        example = torch.zeros(*input_shape, dtype=next(model.parameters()).dtype)
        flops, macs = count_flops(model, example)
        act = activation_peak_bytes(model, example)
    finally:
        model.train(was_training)
    param_bytes = sum(t.numel() * t.element_size() for t in (*model.parameters(), *model.buffers()))
    return Profile(
        params=count_params(model), flops=flops, macs=macs, peak_memory_mb=(param_bytes + act) / MB,
        param_bytes=param_bytes, activation_peak_bytes=act,
    )
