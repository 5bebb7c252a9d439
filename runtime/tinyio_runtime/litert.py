"""The LiteRT backend: a `.tflite` model run on ai_edge_litert's Interpreter (default XNNPACK delegate), behind the
small part of ONNX Runtime's session interface the reckoner uses (`get_inputs`, `get_outputs`, `get_modelmeta`,
`run`), so :class:`~tinyio_runtime.DeadReckoner` and :func:`~tinyio_runtime.reckon_offline` take a `.tflite`
path as they take an `.onnx` one (`model.load_session` picks this backend by the suffix).

ai_edge_litert is imported only when a `.tflite` file is opened: the runtime needs it for nothing else. The
model's `tinyio.*` metadata are the flatbuffer's metadata entries (name -> UTF-8 bytes), as the exporter writes
them. A quantized input or output (int8 I/O) is fed and read through its scale and zero point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np


@dataclass(frozen=True)
class TensorArg:
    """One input or output, as ONNX Runtime's NodeArg describes it (name, shape, type)."""

    name: str
    shape: List[int]
    type: str = "tensor(float)"


@dataclass(frozen=True)
class ModelMeta:
    """The model's metadata, as ONNX Runtime's ModelMetadata holds it."""

    custom_metadata_map: Dict[str, str]


def read_metadata(path) -> Dict[str, str]:
    """The `tinyio.*` metadata entries of a `.tflite` file (name -> text)."""
    from ai_edge_litert import schema_py_generated as schema

    with open(path, "rb") as handle:
        data = handle.read()
    model = schema.Model.GetRootAsModel(data, 0)
    out = {}
    for i in range(model.MetadataLength()):
        entry = model.Metadata(i)
        name = entry.Name().decode("utf-8", "replace")
        if name.startswith("tinyio."):
            out[name] = model.Buffers(entry.Buffer()).DataAsNumpy().tobytes().decode("utf-8", "replace")
    return out


class LiteRTSession:
    """A `.tflite` file on LiteRT with `threads` threads, looking like an ONNX Runtime session to the reckoner."""

    def __init__(self, path, threads: int = 1) -> None:
        from ai_edge_litert.interpreter import Interpreter

        self.path = str(path)
        self._interpreter = Interpreter(model_path=self.path, num_threads=int(threads))
        self._interpreter.allocate_tensors()
        self._inp = self._interpreter.get_input_details()[0]
        self._out = self._interpreter.get_output_details()[0]
        signature = next(iter(self._interpreter.get_signature_list().values()), {})
        self._names = (next(iter(signature.get("inputs", [])), "imu"), next(iter(signature.get("outputs", [])),
                                                                            "velocity"))
        self._meta = read_metadata(self.path)

    def get_inputs(self) -> List[TensorArg]:
        return [TensorArg(self._names[0], [int(d) for d in self._inp["shape"]])]

    def get_outputs(self) -> List[TensorArg]:
        return [TensorArg(self._names[1], [int(d) for d in self._out["shape"]])]

    def get_modelmeta(self) -> ModelMeta:
        return ModelMeta(dict(self._meta))

    def _quantized(self, detail: Dict[str, Any]) -> Optional[tuple]:
        scale, zero = detail["quantization"]
        return (scale, zero) if np.issubdtype(detail["dtype"], np.integer) and scale else None

    def run(self, output_names: Optional[Sequence[str]], feed: Dict[str, np.ndarray]) -> List[np.ndarray]:
        """`feed`'s one input through the model (its fixed batch); returns [velocity]."""
        x = np.ascontiguousarray(next(iter(feed.values())), dtype=np.float32)
        q = self._quantized(self._inp)
        if q is not None:
            info = np.iinfo(self._inp["dtype"])
            x = np.clip(np.round(x / q[0]) + q[1], info.min, info.max).astype(self._inp["dtype"])
        self._interpreter.set_tensor(self._inp["index"], x)
        self._interpreter.invoke()
        y = self._interpreter.get_tensor(self._out["index"])
        q = self._quantized(self._out)
        y = (y.astype(np.float32) - q[1]) * q[0] if q is not None else y.copy()
        return [np.asarray(y, np.float32)]
