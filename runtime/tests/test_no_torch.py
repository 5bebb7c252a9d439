"""tinyio_runtime must work without torch and without tinyio_export (the phone-side toolchain)."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

PKG = Path(__file__).resolve().parents[1] / "tinyio_runtime"
ALLOWED_TOP_LEVEL = {"numpy", "onnxruntime"}
ALLOWED_LAZY = {"h5py", "matplotlib", "ai_edge_litert"}  # inside functions only, when a feature needs them
# (ai_edge_litert: the optional LiteRT backend, opened only for a .tflite model)


def _model(path):
    w = numpy_helper.from_array((np.random.default_rng(0).standard_normal((2, 6, 3)) * 0.1).astype(np.float32), "w")
    g = helper.make_graph([helper.make_node("Conv", ["imu", "w"], ["c"], kernel_shape=[3]),
                           helper.make_node("ReduceMean", ["c"], ["velocity"], axes=[2], keepdims=0)], "g",
                          [helper.make_tensor_value_info("imu", TensorProto.FLOAT, ["b", 6, 200])],
                          [helper.make_tensor_value_info("velocity", TensorProto.FLOAT, ["b", 2])], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200"}.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
    return str(path)


SCRIPT = r"""
import json, sys
import numpy as np
import tinyio_runtime
from tinyio_runtime import DeadReckoner, reckon_offline
from tinyio_runtime.cli import main
from tinyio_runtime.io import write_recording_csv
model, csv_path, out_path = sys.argv[1:4]
n = 1000
t = np.arange(n) / 200.0
g = np.zeros((n, 3)); a = np.tile([0.0, 0.0, 9.81], (n, 1)); q = np.tile([1.0, 0, 0, 0], (n, 1))
rk = DeadReckoner(model)
rows = [rk.push(t[i], g[i], a[i], q[i]) for i in range(n)]
est = rk.push_many(t + 10.0, g, a, q)
t_est, pos = reckon_offline(model, t, g, a, q)
write_recording_csv(csv_path, t, g, a, q)
code = main([model, "--input", csv_path, "--out", out_path, "--json"])
bad = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "tinyio_export", "h5py", "matplotlib"))
print(json.dumps({"code": code, "estimates": rk.stats.estimates, "bad": bad}))
"""


def test_runtime_runs_without_torch_or_tinyio_export(tmp_path):
    model = _model(tmp_path / "m.onnx")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PKG.parent)  # the runtime only; not the repo root (tinyio_export)
    r = subprocess.run([sys.executable, "-c", SCRIPT, model, str(tmp_path / "r.csv"), str(tmp_path / "o.csv")],
                       capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["code"] == 0 and res["estimates"] > 0
    assert res["bad"] == [], res["bad"]  # no torch, no tinyio_export; h5py/matplotlib not needed for CSV


def test_imports_are_stdlib_numpy_onnxruntime_only():
    stdlib = set(sys.stdlib_module_names)
    for f in sorted(PKG.glob("*.py")):
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: inside the package
                    continue
                names = [node.module.split(".")[0]]
            else:
                continue
            for name in names:
                if name in stdlib or name in ALLOWED_TOP_LEVEL:
                    continue
                assert name in ALLOWED_LAZY, f"{f.name}:{node.lineno} imports {name}"
                assert node.col_offset > 0, f"{f.name}:{node.lineno}: {name} must be imported lazily"
