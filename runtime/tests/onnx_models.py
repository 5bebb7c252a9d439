"""Small hand-built ONNX models for the runtime's tests (no torch): the TinyIO contract, known weights."""
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

WINDOW_METADATA = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200"}


def conv_model(path, metadata=WINDOW_METADATA) -> str:
    """imu [b, 6, 200] -> Conv k5 s2 -> ReLU -> Conv k3 -> mean over time -> velocity [b, 2]; seeded weights."""
    rng = np.random.default_rng(0)
    arrs = {"w1": rng.standard_normal((8, 6, 5)) * 0.15, "b1": rng.standard_normal(8) * 0.1,
            "w2": rng.standard_normal((2, 8, 3)) * 0.15, "b2": rng.standard_normal(2) * 0.1}
    inits = [numpy_helper.from_array(v.astype(np.float32), k) for k, v in arrs.items()]
    nodes = [helper.make_node("Conv", ["imu", "w1", "b1"], ["c1"], kernel_shape=[5], strides=[2], pads=[2, 2]),
             helper.make_node("Relu", ["c1"], ["r1"]),
             helper.make_node("Conv", ["r1", "w2", "b2"], ["c2"], kernel_shape=[3]),
             helper.make_node("ReduceMean", ["c2"], ["velocity"], axes=[2], keepdims=0)]
    return save_model(nodes, inits, path, metadata)


def save_model(nodes, inits, path, metadata=WINDOW_METADATA, opset: int = 17, name: str = "t") -> str:
    """Save a graph with TinyIO's contract (imu [b, 6, 200] -> velocity [b, 2]) and metadata; returns the path."""
    g = helper.make_graph(nodes, name, [helper.make_tensor_value_info("imu", TensorProto.FLOAT, ["b", 6, 200])],
                          [helper.make_tensor_value_info("velocity", TensorProto.FLOAT, ["b", 2])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    for k, v in (metadata or {}).items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
    return str(path)
