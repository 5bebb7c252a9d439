"""verify recomputes: what each file of an export folder must be, derived again from the checkpoint and compared.

The folder (manifest included) is a claim; only the checkpoint is trusted. From it this module makes again:

* each artifact of a deterministic exporter, afresh (`structure_check`): onnx, mobile, executorch, litert must be
  byte for byte what a fresh export writes; ort, torchscript, lite and the Core ML packages hold random or
  hash-ordered bytes (a random archive folder and serialization id, ORT's hash-ordered tables, Core ML's random
  manifest identifiers), so they are compared by content (`compare`): graph, code, tensors, MIL program, spec.
  The searched formats: fp16 is converted again from a fresh export of its source form with each number of
  leading float32 layers the search may keep, and must equal one; litert-int8 (dynamic range) the same from a
  fresh fp32 .tflite; int8's activation ranges come from calibration data and the search's choices, so its float
  graph under the Q/DQ pairs is compared node for node with a fresh export of its source form, each weight within
  half a quantization step (a static full-int8 .tflite is not reproduced: named as not run);
* the reference inputs (the seeded windows, the calibration windows, and the checkpoint's outputs on them), the
  ORT operator config (from a fresh conversion) and the whole conformance kit (from the folder's ONNX files,
  themselves checked above), compared by content (`derived_files`);
* the set of files the exporter writes, which is all the manifest's `files` may list.

What an export in this process made from the same checkpoint is reused (`export.fresh`); what this module
exports it keeps there too, so a second verify in one process exports nothing again.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tinyio_runtime import conformance as rc

from ..data.check_windows import WINDOW_STEP
from ..export import fresh
from ..export.conformance import _onnx_entries, build_kit
from ..export.context import ExportContext
from ..export.formats import FORMATS, operator_config_path
from ..export.fp16 import FP16_SOURCE_KEY
from ..export.int8 import INT8_SOURCE_KEY
from ..export.manifest import REFERENCE_COUNT, REFERENCE_NAME, reference_inputs
from ..export.ort import OPERATOR_CONFIG_KEY
from ..export.step import ExportOptions
from ..onnx_file import build_metadata
from ..util.errors import ToolMissing, first_line
from ..util.files import artifact_exists, artifact_sha256
from .compare import archive_problems, byte_problems, first_lines, mil_problems, onnx_graph_problems, ort_problems
from .results import Check

# how each format is compared with its fresh export (docs/ci.md, "What a PASS proves")
IDENTICAL = {"onnx", "mobile", "executorch", "litert"}  # the exporter is deterministic: the same bytes (the default)
BY_CONTENT = {"ort": ort_problems, "torchscript": archive_problems, "lite": archive_problems,
              "coreml": mil_problems, "coreml-fp16": mil_problems}
SEARCHED = {"int8", "fp16", "litert-int8"}  # made by a search: reproduced from its choices, read from the file
MAX_REFERENCE_COUNT = 4096  # a manifest's reference count beyond this is not regenerated
INT8_MAX_FLOAT_OPS = 64  # the int8 search's default max_excluded (export_artifacts): what it may leave in float


class FreshUnavailable(Exception):
    """What cannot be exported afresh here (a missing tool, an exporter error): the check is not run, and says so."""


class FreshExport:
    """Artifacts and source graphs exported again from `ckpt` into a private temporary folder (never the checked
    folder), each at most once per process (`export.fresh`)."""

    def __init__(self, ckpt: Any, ref_x: np.ndarray, ref_y: np.ndarray) -> None:
        self.ckpt, self.sha, self.key = ckpt, ckpt.sha256, fresh.checkpoint_key(ckpt)
        self.ref_x, self.ref_y = ref_x, ref_y
        self._dir: Path | None = None
        self._ctx: ExportContext | None = None
        self.exported: list[str] = []  # what this run exported afresh (the rest came from this process's exports)

    def _context(self) -> ExportContext:
        if self._ctx is None:
            self._dir = Path(tempfile.mkdtemp(prefix="tinyio-verify-fresh-"))
            (self._dir / "work").mkdir()
            self._ctx = ExportContext(self._dir, self._dir / "work", self.ckpt.deploy_model(), self.ckpt, self.ref_x,
                                      self.ref_y, {"artifacts": [], "skipped": [], "failed": []}, False, True)
        return self._ctx

    def close(self) -> None:
        """Remove the private folder (what was kept in `export.fresh` stays for the process)."""
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir, self._ctx = None, None

    def meta(self, precision: str) -> dict[str, str]:
        """The `tinyio.*` metadata the exporter writes into a `precision` file of this checkpoint."""
        return build_metadata(self.ckpt.deploy_model().config, self.sha, precision)

    def kept(self, key: str) -> list[Path]:
        return fresh.recall(self.key, key)

    def artifact(self, name: str) -> Path:
        """The artifact `name` as this checkpoint exports it (a deterministic format), made once per process."""
        kept = self.kept(name)
        if kept:
            return kept[0]
        ctx = self._context()
        for base in FORMATS[name].needs:  # e.g. the .ort is converted from the .onnx: staged where it looks
            staged, made = ctx.path(base), self.artifact(base)
            if not artifact_exists(staged):
                if made.is_dir():
                    shutil.copytree(made, staged)
                else:
                    shutil.copyfile(made, staged)
        try:
            if FORMATS[name].tool is not None:
                FORMATS[name].tool()
            FORMATS[name].write(ctx, ExportOptions())
        except ToolMissing as exc:
            raise FreshUnavailable(f"not exported afresh here: {exc}") from None
        except Exception as exc:  # the exporter failed here: nothing to compare with
            raise FreshUnavailable(f"cannot export {name} afresh here ({first_line(exc)})") from None
        self.exported.append(name)
        return fresh.remember(self.key, name, ctx.path(name)) or ctx.path(name)

    def source(self, key: str) -> Path:
        """A graph a searched format is made from: the pre-processed int8 source, or the fp16 source."""
        kept = self.kept(key)
        if kept:
            return kept[0]
        from ..export.onnx import export_onnx
        from ..quantize.qdq import pre_process

        ctx = self._context()
        form = ctx.source("int8" if key == INT8_SOURCE_KEY else "fp16")  # the form the format's row is made from
        path = ctx.work / f"{form.name}.onnx"
        try:
            export_onnx(ctx.deploy, path, self.meta("fp32"), self.ref_x[:8], ctx.work, graph_form=form)
            if key == INT8_SOURCE_KEY:
                path = pre_process(path, ctx.work / "int8-pre.onnx")
        except Exception as exc:
            raise FreshUnavailable(f"cannot export the {form.name} form afresh here ({first_line(exc)})") from None
        self.exported.append(form.name)
        return fresh.remember(self.key, key, path) or path

    def operator_config(self) -> Path:
        """The operator config a fresh conversion of this checkpoint's .onnx writes."""
        kept = self.kept(OPERATOR_CONFIG_KEY)
        if kept:
            return kept[0]
        self.artifact("ort")
        path = self._context().operator_config_path()
        if not path.is_file():  # the .ort came from this process's export, whose config was not kept
            raise FreshUnavailable("no operator config from a fresh conversion")
        return fresh.remember(self.key, OPERATOR_CONFIG_KEY, path) or path

    def workdir(self) -> Path:
        return self._context().work


# ------------------------------------------------------------------------------------------ structure
def structure_check(entry: Mapping[str, Any], directory: Path, made: FreshExport) -> Check:
    """The artifact against what the checkpoint exports to (module docstring: how each format is compared)."""
    name, path = entry["name"], directory / entry["path"]
    if not artifact_exists(path):
        return Check("structure", "skipped", "not compared: artifact file missing")
    if name not in FORMATS:
        return Check("structure", "failed", f"{name!r} is not a format the exporter writes")
    try:
        if name in SEARCHED:
            same = [p for p in made.kept(name) if artifact_sha256(p) == artifact_sha256(path)]
            if same:  # what an export in this process made from this checkpoint
                return Check("structure", "passed", f"identical to the {name} file exported from this checkpoint "
                                                    "in this process", {"compared_with": "this process's export"})
            return {"int8": _int8_structure, "fp16": _fp16_structure,
                    "litert-int8": _litert_int8_structure}[name](path, made)
        want = made.artifact(name)
    except FreshUnavailable as exc:
        return Check("structure", "skipped", str(exc), {"not_run_here": str(exc)})
    if name in BY_CONTENT:
        problems = BY_CONTENT[name](path, want)
        how = "by content"
    else:  # IDENTICAL, and any format added to the table: its exporter is taken to be deterministic
        problems = byte_problems(path, want)
        if problems and path.suffix == ".onnx":
            problems = onnx_graph_problems(path, want) or problems
        how = "byte for byte"
    details = {"compared_with": f"a fresh export of {name}", "rule": how}
    if problems:
        return Check("structure", "failed", f"not what this checkpoint exports to: {first_lines(problems)}", details)
    return Check("structure", "passed", f"identical to a fresh export from the checkpoint ({how})", details)


def _fp16_structure(path: Path, made: FreshExport) -> Check:
    """fp16: converted again from a fresh export of its source form, with 0, 1, ... leading layers in float32."""
    import onnx

    from ..quantize.fp16 import FP16_MAX_FLOAT_LAYERS, convert_fp16, layer_groups

    source = made.source(FP16_SOURCE_KEY)
    groups = layer_groups(onnx.load(str(source), load_external_data=False))
    target = path.read_bytes()
    first = None
    for k in range(min(len(groups), FP16_MAX_FLOAT_LAYERS + 1)):
        candidate = made.workdir() / f"fp16-{k}.onnx"
        convert_fp16(source, candidate, made.meta("fp16"), keep_float=[n for _, names in groups[:k] for n in names])
        first = first or candidate
        if candidate.read_bytes() == target:
            fresh.remember(made.key, "fp16", candidate)
            return Check("structure", "passed", f"identical to the fp16 conversion of a fresh export with {k} leading "
                                                "layer(s) in float32", {"float32_layers": [g for g, _ in groups[:k]]})
    problems = onnx_graph_problems(path, first) if first is not None else []
    return Check("structure", "failed", "not the fp16 conversion of a fresh export with 0 to "
                                        f"{FP16_MAX_FLOAT_LAYERS} leading layers in float32"
                 + (f" (against all in fp16: {first_lines(problems, 2)})" if problems else ""))


def float_weight_ops(path: Path) -> tuple[int, int]:
    """(weight-bearing ops of an ONNX file that read float weights, all of them), DPAA's channel means apart (the
    int8 export always keeps those float, `quantize.qdq.always_float_nodes`)."""
    import onnx

    from ..artifact_contents import WEIGHT_INPUT
    from ..onnx_file import CHANNEL_MEAN_PREFIX

    graph = onnx.load(str(path)).graph
    inits = {i.name for i in graph.initializer}
    producer = {out: node for node in graph.node for out in node.output}
    floats = total = 0
    for node in graph.node:
        index = WEIGHT_INPUT.get(node.op_type)
        if index is None or len(node.input) <= index or node.name.startswith(CHANNEL_MEAN_PREFIX):
            continue
        weight = node.input[index]
        source = producer.get(weight)
        quantized = source is not None and source.op_type == "DequantizeLinear" and source.input[0] in inits
        if quantized or weight in inits:
            total += 1
            floats += 0 if quantized else 1
    return floats, total


def _int8_structure(path: Path, made: FreshExport) -> Check:
    """int8: its float graph under the Q/DQ pairs against a fresh export of the int8 source form (module docstring),
    with no more weight ops left in float than the int8 search may leave (`max_excluded`, 64 by default)."""
    problems = onnx_graph_problems(path, made.source(INT8_SOURCE_KEY), dequantize=True, metadata=False)
    floats, total = float_weight_ops(path)
    if floats > INT8_MAX_FLOAT_OPS:
        problems.append(f"{floats} of its {total} weight ops compute in float: more than the int8 search leaves "
                        f"({INT8_MAX_FLOAT_OPS}): an int8 file in name only")
    rule = (f"the float graph its Q/DQ pairs encode, node for node, against a fresh export of the "
            f"{FORMATS['int8'].source.name} graph form (pre-processed as the quantizer's input); each weight within "
            "half its quantization step; the "
            "activation ranges are calibrated (not reproduced: judged by the tensor checks)")
    if problems:
        return Check("structure", "failed", f"not a quantization of what this checkpoint exports to: "
                                            f"{first_lines(problems)}", {"rule": rule})
    return Check("structure", "passed", "its float graph and weights are a fresh export's (int8 rule: "
                                        "node for node, weights within half a step)", {"rule": rule})


def _litert_int8_structure(path: Path, made: FreshExport) -> Check:
    """litert-int8: the dynamic-range int8 of a fresh fp32 .tflite with 0, 1, ... leading layers in float."""
    from ..export.litert import LITERT_MAX_FLOAT_LAYERS, with_metadata
    from ..quantize.tflite import quantize_dynamic, tflite_layer_groups

    target = path.read_bytes()
    if _tflite_input_is_integer(target):
        why = ("a static full-int8 .tflite (integer input) is calibrated on data: not reproduced here; its tensors "
               "and trajectories are checked")
        return Check("structure", "skipped", why, {"not_run_here": why})
    data = with_metadata(made.artifact("litert").read_bytes(), made.meta("int8"))
    groups = tflite_layer_groups(data)
    for k in range(min(LITERT_MAX_FLOAT_LAYERS, len(groups) - 1) + 1):
        candidate = quantize_dynamic(data, [n for _, names in groups[:k] for n in names])
        if candidate == target:
            return Check("structure", "passed", f"identical to the dynamic-range int8 of a fresh .tflite with {k} "
                                                "leading layer(s) in float",
                         {"float_layers": [g for g, _ in groups[:k]]})
    return Check("structure", "failed", "not the dynamic-range int8 of a fresh conversion with 0 to "
                                        f"{LITERT_MAX_FLOAT_LAYERS} leading layers in float")


def _tflite_input_is_integer(data: bytes) -> bool:
    try:
        from ai_edge_litert import schema_py_generated as schema
    except ImportError:
        return False
    model = schema.ModelT.InitFromPackedBuf(data, 0)
    graph = model.subgraphs[0]
    return graph.tensors[graph.inputs[0]].type in (schema.TensorType.INT8, schema.TensorType.UINT8)


# ------------------------------------------------------------------------------------------ derived files
def reference_problems(directory: Path, manifest: Mapping[str, Any], ckpt: Any,
                       calibration: Any) -> tuple[list[str], list[str]]:
    """The reference inputs regenerated (seeded windows, calibration windows) and the checkpoint's outputs on them,
    against the folder's file; (problems, warnings). `calibration`: the calibration windows the export used, or
    None when there were none, or a string saying why they cannot be made here."""
    from ..export.manifest import load_reference
    from ..util.runs import run_torch

    try:
        inputs, outputs = load_reference(directory)
        with np.load(directory / REFERENCE_NAME) as data:
            members = sorted(data.files)
    except Exception as exc:  # missing, not an npz, other arrays
        return [f"{REFERENCE_NAME} cannot be read ({first_line(exc)})"], []
    if members != ["inputs", "outputs"]:
        return [f"{REFERENCE_NAME} holds {', '.join(members)}: the exporter writes inputs and outputs only"], []
    config = ckpt.config
    claimed = (manifest.get("reference_inputs") or {}).get("count", REFERENCE_COUNT)
    count = claimed if isinstance(claimed, int) and not isinstance(claimed, bool) and 0 < claimed <= \
        MAX_REFERENCE_COUNT else REFERENCE_COUNT
    problems, warnings = [], []
    if isinstance(calibration, str):  # the data part cannot be regenerated: the seeded part and the outputs can
        warnings.append(f"{REFERENCE_NAME}: the calibration windows were not regenerated ({calibration})")
        claimed_data = (manifest.get("reference_inputs") or {}).get("data_windows", count // 2)
        n_data = claimed_data if isinstance(claimed_data, int) and not isinstance(claimed_data, bool) and \
            0 <= claimed_data <= count // 2 else count // 2
        # the seeded windows follow the calibration ones, drawn from one stream: the first count - n_data of it
        want = reference_inputs(config.window, count=count, data_windows=None, channels=config.in_channels)[0]
        want = want[:count - n_data]
        got = np.asarray(inputs)
        if got.shape[0] != count or got.shape[1:] != want.shape[1:] or not np.array_equal(got[n_data:], want):
            problems.append(f"{REFERENCE_NAME}: its seeded windows are not the exporter's")
    else:
        want, _ = reference_inputs(config.window, count=count, data_windows=calibration, channels=config.in_channels)
        if np.asarray(inputs).shape != want.shape or not np.array_equal(inputs, want):
            problems.append(f"{REFERENCE_NAME}: its inputs are not the exporter's (shape {list(np.shape(inputs))}, "
                            f"expected {list(want.shape)}: the seeded windows and the calibration windows)")
    x = np.asarray(inputs, np.float32)
    if x.ndim == 3 and x.shape[1:] == (config.in_channels, config.window) and np.isfinite(x).all():
        y = run_torch(ckpt.model, x, batch=256)
        got_y = np.asarray(outputs, np.float64)
        if got_y.shape != y.shape or not np.allclose(got_y, y, rtol=1e-5, atol=1e-6):
            problems.append(f"{REFERENCE_NAME}: its outputs are not the checkpoint's on its inputs")
    elif not problems:
        problems.append(f"{REFERENCE_NAME}: its inputs are not finite windows of the model's shape")
    return problems, warnings


def operator_config_problems(directory: Path, arch: str, made: FreshExport) -> list[str]:
    """The .ort's operator config against the one a fresh conversion writes (line for line)."""
    name = operator_config_path(arch)
    path = directory / name
    if not path.is_file():
        return [f"{name} is missing (the exporter writes it beside the .ort)"]
    try:
        want = made.operator_config().read_text().splitlines()
    except FreshUnavailable as exc:
        return [f"{name}: {exc}"]
    got = path.read_text(errors="replace").splitlines()
    if got != want:
        lost = [line for line in want if line not in got]
        added = [line for line in got if line not in want]
        return [f"{name} is not what a fresh conversion writes ({len(lost)} line(s) missing, {len(added)} added"
                + (f": {(lost or added)[0][:80]!r}" if lost or added else "") + ")"]
    return []


_KITS: dict[str, Path] = {}  # what a kit was built from -> the kit (deterministic: built once per process)


NO_KIT = "no fp32 ONNX artifact"


def regenerated_kit(directory: Path, manifest: Mapping[str, Any]) -> tuple[Path | None, str]:
    """The conformance kit the exporter writes for this folder's ONNX files and manifest entries, built afresh;
    (kit folder, '') or (None, why none is written)."""
    entries = _onnx_entries(manifest, directory)
    if "fp32" not in entries:
        return None, f"{NO_KIT}: the exporter writes no kit"
    key = json.dumps([[p, artifact_sha256(directory / e["path"]), e["path"], e.get("sha256"), e.get("tolerance")]
                      for p, e in entries.items()], sort_keys=True, default=str)
    if key in _KITS and _KITS[key].is_dir():
        return _KITS[key], ""
    target = Path(tempfile.mkdtemp(prefix="tinyio-verify-kit-")) / rc.KIT_DIRNAME
    try:
        build_kit(target, directory, entries)
    except Exception as exc:
        shutil.rmtree(target.parent, ignore_errors=True)
        return None, f"the kit cannot be built from the folder's ONNX files ({first_line(exc)})"
    _KITS[key] = target
    return target, ""


def kit_problems(directory: Path, kit: Path) -> list[str]:
    """Every file of the folder's kit against the regenerated one, by content."""
    problems = []
    folder = directory / rc.KIT_DIRNAME
    want = sorted(p.relative_to(kit).as_posix() for p in kit.rglob("*") if p.is_file())
    have = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()) if folder.is_dir() else []
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    if missing:
        problems.append(f"{len(missing)} kit file(s) missing: {', '.join(missing[:3])}")
    if extra:
        problems.append(f"{len(extra)} file(s) in the kit the exporter does not write: {', '.join(extra[:3])}")
    differ = [name for name in set(want) & set(have) if not _same_content(folder / name, kit / name)]
    if differ:
        problems.append(f"{len(differ)} kit file(s) differ from the kit regenerated from this folder's ONNX files: "
                        f"{', '.join(sorted(differ)[:3])}")
    return problems


def _same_content(got: Path, want: Path) -> bool:
    """Equal bytes, or (numbers computed by ONNX Runtime on another run) JSON / CSV / npz equal within 1e-6
    relative, text apart."""
    a, b = got.read_bytes(), want.read_bytes()
    if a == b:
        return True
    try:
        if want.suffix == ".json":
            return _close(json.loads(a), json.loads(b))
        if want.suffix == ".csv":
            ta, tb = a.decode().splitlines(), b.decode().splitlines()
            if len(ta) != len(tb) or ta[:1] != tb[:1]:
                return False
            return all(_close(_numbers(x), _numbers(y)) for x, y in zip(ta[1:], tb[1:]))
        if want.suffix == ".npz":
            import io

            with np.load(io.BytesIO(a)) as x, np.load(io.BytesIO(b)) as y:
                return set(x.files) == set(y.files) and all(
                    x[k].shape == y[k].shape and (np.array_equal(x[k], y[k]) or (
                        x[k].dtype.kind == "f" and np.allclose(x[k], y[k], rtol=1e-6, atol=1e-7))) for k in x.files)
    except (ValueError, UnicodeDecodeError):
        return False
    return False


def _numbers(line: str) -> list[Any]:
    out: list[Any] = []
    for part in line.split(","):
        try:
            out.append(float(part))
        except ValueError:
            out.append(part)
    return out


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(
                b, (int, float)):
            return False
        return bool(np.isclose(a, b, rtol=1e-6, atol=1e-7))
    return a == b


def calibration_for(manifest: Mapping[str, Any], config: Any) -> Any:
    """The calibration windows an export of this manifest used for its reference inputs: None (there were none),
    the windows, or a string saying why they cannot be made here."""
    from tinyio_runtime.ronin import load_sequences

    from ..quantize import calibration_windows

    info = manifest.get("reference_inputs") or {}
    path = info.get("calibration_data")
    if not path:
        return None
    most = info.get("calibration_windows_max", 512)
    most = most if isinstance(most, int) and not isinstance(most, bool) and 0 < most <= 65536 else 512
    try:
        sequences = load_sequences(path)
        return calibration_windows(sequences, config.window, WINDOW_STEP, most)
    except Exception as exc:
        return f"calibration data {path}: {first_line(exc)}"
