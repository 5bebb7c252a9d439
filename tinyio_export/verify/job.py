"""The verify job: one checkpoint and one export folder through every check (see the package docstring)."""
from __future__ import annotations

import copy
import inspect
import os
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import torch

from tinyio_runtime.conformance import KIT_DIRNAME
from tinyio_runtime.reckoner import DeadReckoner
from tinyio_runtime.ronin import SequenceFormatError, load_sequences

from ..checkpoint import Checkpoint, load_checkpoint
from ..console import step
from ..data.bundled import bundled_sequences_dir
from ..data.check_windows import WINDOW_STEP, NoUsableWindows, crop_sequences, edge_case_windows, select_windows
from ..evaluate import evaluate_sequences, torch_predictor
from ..export.formats import FORMATS, operator_config_path
from ..export.manifest import REFERENCE_COUNT, REFERENCE_NAME, reference_inputs
from ..util.errors import first_line
from ..util.files import artifact_exists, artifact_size
from ..util.mlpackage import reference_weights
from ..util.runners import cannot_run_here, load_runner
from ..util.runs import run_torch
from ..verify_rules import TRAJECTORY_SECONDS, trajectory_seconds_for, typical_speed
from .checks import (
    Recorder,
    batch_check,
    budget_check,
    contents_check,
    file_check,
    guarded,
    reference_run,
    source_check,
    tensor_check,
    timed,
    trajectory_check,
    velocity_errors,
)
from .manifest import (
    VerifyInputError,
    folder_result,
    read_manifest,
    required_formats,
    required_results,
    unexported_result,
)
from .recompute import (
    MAX_REFERENCE_COUNT,
    NO_KIT,
    FreshExport,
    calibration_for,
    kit_problems,
    operator_config_problems,
    reference_problems,
    regenerated_kit,
    structure_check,
)
from .results import ArtifactResult, Check, VerifyReport

# the reckoner runs the windows one push completes in batches of up to this many (a phone streams at batch 1)
RECKONER_CHUNK = int(inspect.signature(DeadReckoner.__init__).parameters["max_batch"].default)
BATCH_SIZES = (1, 2, RECKONER_CHUNK)  # 2: DeadReckoner's match_offline runs each window beside a zero window
FRESH_WINDOWS, STILL_WINDOWS = 48, 8  # drawn for each run (its seed in the report), beside the fixed windows


def load_check_sequences(data: Any) -> tuple[list[Any], str]:
    if data is None:

        data = bundled_sequences_dir("heldout")
    if isinstance(data, (str, os.PathLike)):
        try:
            return load_sequences(data), str(data)
        except (SequenceFormatError, FileNotFoundError) as exc:
            raise VerifyInputError(str(exc)) from None
    seqs = list(data)
    if not seqs:
        raise VerifyInputError("no sequences given")
    return seqs, f"{len(seqs)} sequences given in memory"


def verify(
    ckpt: Any, artifact_dir: str | os.PathLike, *, data: Any = None, budget: Any = None,
    windows: int = 256, seed: int = 0, trajectory_seconds: float = TRAJECTORY_SECONDS,
    names: Iterable[str] | None = None,
    threads: int | None = 1, progress: bool = False, require: Iterable[str] | str | None = None,
    fresh_seed: int | None = None,
) -> VerifyReport:
    """Check every artifact of `artifact_dir` (its manifest.json) against the checkpoint `ckpt`.

    `ckpt`: a checkpoint path or a loaded `Checkpoint`. `data`: a folder of RoNIN-layout sequences or a
    list of loaded sequences (default: the bundled synthetic held-out split). `budget`: a budget TOML
    (default: models/<arch>/budget.toml), or False to skip the budget check. `windows`: real windows in
    the tensor check; `trajectory_seconds`: data per artifact for the trajectory check (an int8 file gets
    `verify_rules.INT8_TRAJECTORY_FACTOR` times it: its error is noise); `names`: only these
    artifacts; `threads`: torch threads meanwhile (1, the fastest on a shared CPU; None leaves torch's
    setting; ONNX Runtime sessions use one thread); `require`: formats the manifest must hold (names or a
    comma list; default `names` if given, else DEFAULT_REQUIRED: every format the exporter always writes);
    `fresh_seed`: the seed of the windows drawn for this run (default: a new one each run, in the report).
    Everything verify can derive from the checkpoint it derives again and compares (`verify.recompute`).
    Raises CheckpointError / BudgetError /
    VerifyInputError for unusable input; check failures are in the report (`.passed`, `.failures()`).
    """
    names = list(names) if names is not None else None  # read twice below: a generator would be used up
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        return _verify(ckpt, artifact_dir, data=data, budget=budget, windows=windows, seed=seed,
                       trajectory_seconds=trajectory_seconds, names=names, progress=progress,
                       require=required_formats(require, names),
                       fresh_seed=secrets.randbits(32) if fresh_seed is None else int(fresh_seed))
    finally:
        torch.set_num_threads(previous_threads)


@dataclass
class CheckInputs:
    """What every artifact is run on: real windows, edge cases and trajectory crops, and their description."""

    x_real: np.ndarray
    x_edge: np.ndarray
    edge_names: list[str]
    sequences: list[Any]  # the trajectory check's crops
    int8_sequences: list[Any]  # the same for int8 files: longer (verify_rules.trajectory_seconds_for)
    window: int
    info: dict[str, Any]
    x_fresh: np.ndarray | None = None  # drawn for this run: real windows at random starts, a phone lying still,
    fresh_kinds: list[str] | None = None  # and the edge cases ('real', 'still', 'edge' per window)


def fresh_windows(sequences: list[Any], window: int, channels: int, seed: int, count: int = FRESH_WINDOWS,
                  still: int = STILL_WINDOWS) -> tuple[np.ndarray, list[str]]:
    """Windows drawn with `seed`: `count` real ones at random starts of random sequences (any frame, not the fixed
    windows' grid), and `still` of a phone lying still (gravity on z, sensor noise and a small bias), in the model
    frame; so a file that recognises verify's fixed windows, or a phone at rest, cannot hide."""
    rng = np.random.default_rng(seed)
    usable = [s for s in sequences if s.n_frames > window]
    real = []
    for _ in range(count if usable else 0):
        seq = usable[int(rng.integers(len(usable)))]
        start = int(rng.integers(seq.n_frames - window + 1))
        real.append(np.asarray(seq.features[start:start + window].T, np.float32))
    rest = np.zeros((still, channels, window), np.float32)
    if channels >= 6:
        rest[:, :3] = rng.normal(0, 0.002, (still, 3, window)) + rng.normal(0, 0.003, (still, 3, 1))
        rest[:, 3:6] = rng.normal(0, 0.02, (still, 3, window)) + rng.normal(0, 0.05, (still, 3, 1))
        rest[:, 5] += 9.81
    x = np.concatenate([np.stack(real) if real else np.zeros((0, channels, window), np.float32), rest])
    return np.ascontiguousarray(x, np.float32), ["real"] * len(real) + ["still"] * still


def pick_inputs(data: Any, config: Any, windows: int, seed: int, trajectory_seconds: float,
                fresh_seed: int | None = None) -> CheckInputs:
    """The check inputs from `data` (default: the bundled held-out split); VerifyInputError when none is usable."""
    window = int(config.window)
    sequences, data_label = load_check_sequences(data)
    try:
        x_real, info = select_windows(sequences, window, windows, seed)
    except NoUsableWindows as exc:
        raise VerifyInputError(str(exc)) from None
    edge_names, x_edge = edge_case_windows(window, config.in_channels)
    crops = crop_sequences(sequences, trajectory_seconds, window)
    int8_crops = crop_sequences(sequences, trajectory_seconds_for("int8", trajectory_seconds), window)
    info.update({"data": data_label, "edge_cases": edge_names,
                 "trajectory_sequences": [{"sequence": s.name, "frames": int(s.n_frames),
                                           "seconds": round(float(s.duration), 2)} for s in crops],
                 "trajectory_seconds": round(sum(float(s.duration) for s in crops), 2),
                 "int8_trajectory_seconds": round(sum(float(s.duration) for s in int8_crops), 2)})
    inputs = CheckInputs(x_real, x_edge, edge_names, crops, int8_crops, window, info)
    if fresh_seed is not None:
        x, kinds = fresh_windows(sequences, window, config.in_channels, fresh_seed)
        inputs.x_fresh = np.concatenate([x, x_edge]).astype(np.float32)
        inputs.fresh_kinds = kinds + ["edge"] * len(x_edge)
        info["fresh"] = {"seed": fresh_seed, "real_windows": kinds.count("real"), "still_windows": kinds.count("still"),
                         "edge_cases": len(x_edge), "batches": list(BATCH_SIZES),
                         "description": "drawn for this run: real windows at random starts, a phone lying still, "
                                        "and the edge cases, fed at each batch size"}
    return inputs


def reference_outputs(model: Any, form: str, inputs: CheckInputs) -> tuple[dict, dict, dict]:
    """The checkpoint model's velocities (float32, judged; float64, reported), its trajectories, and their summary."""
    model64 = copy.deepcopy(model).double().eval()
    ref = {
        "real32": reference_run(model, inputs.x_real, torch.float32),
        "real64": reference_run(model64, inputs.x_real, torch.float64),
        "edge32": reference_run(model, inputs.x_edge, torch.float32),
        "edge64": reference_run(model64, inputs.x_edge, torch.float64),
    }
    del model64
    recorder = Recorder(torch_predictor(model))
    ref_traj = (evaluate_sequences(recorder, inputs.sequences, inputs.window, WINDOW_STEP) if inputs.sequences
                else {"mean": {}, "sequences": []})
    ref_traj["velocities"] = recorder.all()
    if inputs.x_fresh is not None:
        ref["fresh32"] = reference_run(model, inputs.x_fresh, torch.float32)
    summary = {
        "model": f"{form}-form checkpoint model, eval mode, torch {torch.__version__}",
        "fp32_vs_fp64_real": velocity_errors(ref["real32"], ref["real64"]),
        "fp32_vs_fp64_edge": velocity_errors(ref["edge32"], ref["edge64"]),
        "trajectory": {"mean": ref_traj["mean"], "sequences": ref_traj["sequences"]},
    }
    return ref, ref_traj, summary


def artifact_result(entry: Mapping[str, Any], directory: Path, config: Any, manifest: Mapping[str, Any],
                    inputs: CheckInputs, ref: dict, ref_traj: dict,
                    weights: Callable[[], Mapping[str, Any]] | None = None,
                    made: FreshExport | None = None,
                    int8_traj: Callable[[], dict] | None = None, size_limit: int | None = None) -> ArtifactResult:
    """Every check of one manifest entry: file, contents, structure, then (when it runs here) tensors, batches and
    trajectories.

    `weights()`: the deploy model's conv/linear tensors, for the contents of files whose weights can be read
    but not run here (Core ML packages off macOS); `made`: the fresh exports the structure is compared with (and
    the metadata the exporter writes); `int8_traj()`: the checkpoint model's trajectories on `inputs.int8_sequences`
    (computed once, when the first int8 file needs them); `size_limit`: the most bytes a file of this checkpoint's
    model can hold (`artifact_size_limit`): a larger one is failed unread."""
    res = ArtifactResult(name=entry["name"], format=entry["format"], precision=entry["precision"],
                         runtime=entry["runtime"], path=entry["path"], size_bytes=entry.get("size_bytes"))
    path = directory / entry["path"]
    size = artifact_size(path) if size_limit is not None and artifact_exists(path) else 0
    if size_limit is not None and size > size_limit:
        res.size_bytes = size
        res.checks.append(Check("file", "failed", f"{path.name} holds {size:,} bytes: more than any file of this "
                                                  f"checkpoint's model can ({size_limit:,}; `artifact_size_limit`): "
                                                  "not read", {"size_bytes": size, "size_limit": size_limit}))
        res.checks += [Check(name, "skipped", "not read: the file is larger than the model can be")
                       for name in ("contents", "structure", "tensors", "batches", "trajectories")]
        return res
    res.checks.append(timed(lambda: file_check(entry, directory)))
    file_result = res.checks[-1]
    if file_result.details.get("size_bytes") is not None:
        res.size_bytes = file_result.details["size_bytes"]
    slot_precision = FORMATS[entry["name"]].precision if entry["name"] in FORMATS else entry["precision"]
    expected_meta = made.meta(slot_precision) if made is not None else None
    res.checks.append(timed(lambda: contents_check(entry, directory, config, manifest, weights, expected_meta)))
    if made is not None:
        res.checks.append(timed(lambda: guarded("structure", lambda: structure_check(entry, directory, made))))
    not_here = cannot_run_here(entry["runtime"])
    if not_here is not None:  # named as not run, never passed: it runs where the runtime does
        res.checks += [Check(name, "skipped", f"not run here: {not_here}", {"not_run_here": not_here})
                       for name in ("tensors", "batches", "trajectories")]
        return res
    runner = None
    if artifact_exists(directory / entry["path"]):
        try:
            runner = load_runner(entry, directory)
        except Exception as exc:  # a corrupt file, a runtime that cannot load it
            res.checks.append(Check("tensors", "failed", f"cannot load in {entry['runtime']}: {first_line(exc)}"))
    else:
        res.checks.append(Check("tensors", "skipped", "not run: artifact file missing"))
    if runner is None:
        res.checks += [Check(name, "skipped", "not run: artifact could not be loaded")
                       for name in ("batches", "trajectories")]
        return res
    res.checks.append(timed(lambda: guarded("tensors", lambda: tensor_check(
        entry, runner, inputs.x_real, inputs.x_edge, inputs.edge_names, ref))))
    if inputs.x_fresh is not None:
        res.checks.append(timed(lambda: guarded("batches", lambda: batch_check(
            entry, runner, inputs.x_fresh, inputs.fresh_kinds, ref["fresh32"], BATCH_SIZES,
            typical_speed(ref["real32"])))))
    sequences, reference = inputs.sequences, ref_traj
    if entry["precision"] == "int8" and int8_traj is not None:
        sequences, reference = inputs.int8_sequences, int8_traj()
    res.checks.append(timed(lambda: guarded("trajectories", lambda: trajectory_check(
        entry, runner, sequences, reference, inputs.window))))
    return res


SIZE_FACTOR, SIZE_SLACK = 3, 64 << 20  # bytes per float32 parameter or buffer, times this, plus this


def artifact_size_limit(ckpt: Any) -> int:
    """The most bytes an exported file (or package) of this checkpoint can hold: 3 x its parameters and buffers as
    float32 (a file holds the weights once, in float32 at most; the bundled checkpoint's files are 0.28 x to
    1.04 x), plus 64 MiB for graph, code and metadata. Derived from the checkpoint, never from the manifest: a
    file beyond it is not the model, and is not read (a file of many GB would exhaust memory when loaded)."""
    count = sum(int(t.numel()) for t in ckpt.model.state_dict().values())
    return SIZE_FACTOR * 4 * count + SIZE_SLACK


def unexported_results(manifest: Mapping[str, Any], wanted: set[str] | None, require: Sequence[str]) -> list:
    """The formats the manifest lists as failed (failed here too) or skipped (failed when required)."""
    results = []
    for item in manifest.get("failed", []) or []:
        if wanted is None or item.get("name") in wanted:
            results.append(unexported_result(item, "failed", f"export failed: {item.get('error', '?')}"))
    for item in manifest.get("skipped", []) or []:
        if wanted is None or item.get("name") in wanted:
            status, why = ("failed", "required format not exported") if item.get("name") in require else (
                "skipped", "not exported")
            results.append(unexported_result(item, status, f"{why}: {item.get('reason', '?')}"))
    return results


def regenerated_reference(ckpt: Any, manifest: Mapping[str, Any], calibration: Any) -> tuple[np.ndarray, np.ndarray]:
    """The reference inputs the exporter writes for this manifest, made again, and the checkpoint's outputs on them
    (the probe the fresh exports are checked on)."""
    config = ckpt.config
    claimed = (manifest.get("reference_inputs") or {}).get("count", REFERENCE_COUNT)
    count = claimed if isinstance(claimed, int) and not isinstance(claimed, bool) and 0 < claimed <= \
        MAX_REFERENCE_COUNT else REFERENCE_COUNT
    x, _ = reference_inputs(config.window, count=count, channels=config.in_channels,
                            data_windows=calibration if isinstance(calibration, np.ndarray) else None)
    return x, run_torch(ckpt.model, x, batch=256).astype(np.float32)


def derived_checks(directory: Path, manifest: Mapping[str, Any], ckpt: Any, calibration: Any,
                   made: FreshExport) -> tuple[set[str], list[Check]]:
    """What the exporter writes besides the artifacts for this manifest (the paths `files` may list), and the
    checks of each one's content against its regeneration: reference inputs, operator config, conformance kit."""
    expected, checks = {REFERENCE_NAME}, []
    problems, warnings = reference_problems(directory, manifest, ckpt, calibration)
    what = ("regenerated (seeded and calibration windows, the checkpoint's outputs on them): the same" if not warnings
            else "its seeded windows regenerated and the checkpoint's outputs on all of its windows: the same")
    checks.append(Check("reference_inputs", "failed" if problems else "passed",
                        "; ".join(problems) if problems else what, {"warnings": warnings}))
    if warnings and not problems:  # the manifest's calibration path is a claim: what cannot be read is not run
        checks.append(Check("reference_calibration", "skipped", f"not run: {warnings[0]}",
                            {"not_run_here": warnings[0]}))
    names = {a["name"] for a in manifest["artifacts"]}
    if "ort" in names:
        config_name = operator_config_path(ckpt.config.arch)
        expected.add(config_name)
        problems = operator_config_problems(directory, ckpt.config.arch, made)
        checks.append(Check("operator_config", "failed" if problems else "passed",
                            "; ".join(problems) if problems else f"{config_name}: what a fresh conversion writes"))
    kit, why = regenerated_kit(directory, manifest)
    if kit is not None:
        expected |= {f"{KIT_DIRNAME}/{p.relative_to(kit).as_posix()}" for p in kit.rglob("*") if p.is_file()}
        problems = kit_problems(directory, kit)
        checks.append(Check("conformance_kit", "failed" if problems else "passed",
                            "; ".join(problems) if problems else "regenerated from the folder's ONNX files and the "
                            "project's bounds: every file the same"))
    elif not why.startswith(NO_KIT):
        checks.append(Check("conformance_kit", "failed", why))
    return expected, checks


def _verify(ckpt: Any, artifact_dir: str | os.PathLike, *, data: Any, budget: Any, windows: int, seed: int,
            trajectory_seconds: float, names: Iterable[str] | None, progress: bool,
            require: list[str], fresh_seed: int | None = None) -> VerifyReport:
    start = time.perf_counter()
    quiet = not progress
    directory = Path(artifact_dir)
    if not isinstance(ckpt, Checkpoint):  # first: an unusable checkpoint is named before the folder is read
        ckpt = load_checkpoint(ckpt)
    manifest = read_manifest(directory)
    model = ckpt.model.eval()
    config = model.config
    source = source_check(ckpt, manifest)

    with step("reading data and picking inputs", quiet) as note:
        inputs = pick_inputs(data, config, windows, seed, trajectory_seconds, fresh_seed)
        note["detail"] = (f"{len(inputs.x_real)} windows + {len(inputs.x_edge)} edge cases, "
                          f"{inputs.info['trajectory_seconds']:.0f} s of trajectories")
    with step("reference (checkpoint model, float32 and float64)", quiet) as note:
        ref, ref_traj, reference = reference_outputs(model, ckpt.form, inputs)
        note["detail"] = f"float32 vs float64 max |dv| {reference['fp32_vs_fp64_real']['max_abs']:.2g} m/s"

    wanted = set(names) if names is not None else None
    results: list[ArtifactResult] = []
    deploy_weights: dict[str, Any] = {}

    def weights() -> dict[str, Any]:  # the deploy model's conv/linear tensors, read once, when a file needs them
        if not deploy_weights:
            deploy_weights.update(reference_weights(ckpt.deploy_model()))
        return deploy_weights

    int8_ref: dict[str, Any] = {}

    def int8_traj() -> dict:  # the reference on int8's longer crops, once, when the first int8 file needs it
        if not int8_ref:
            if [s.n_frames for s in inputs.int8_sequences] == [s.n_frames for s in inputs.sequences]:
                int8_ref.update(ref_traj)  # the data holds no more than the short crops
            else:
                recorder = Recorder(torch_predictor(model))
                int8_ref.update(evaluate_sequences(recorder, inputs.int8_sequences, inputs.window, WINDOW_STEP))
                int8_ref["velocities"] = recorder.all()
        return int8_ref

    calibration = calibration_for(manifest, config)
    made = FreshExport(ckpt, *regenerated_reference(ckpt, manifest, calibration))
    size_limit = artifact_size_limit(ckpt)
    try:
        for entry in manifest["artifacts"]:
            if wanted is not None and entry["name"] not in wanted:
                continue
            with step(f"{entry['name']} ({entry['format']}, {entry['precision']}, {entry['runtime']})", quiet) as note:
                res = artifact_result(entry, directory, config, manifest, inputs, ref, ref_traj, weights, made,
                                      int8_traj, size_limit)
                note["detail"] = (
                    "ok" if res.passed else "FAILED: " + "; ".join(c.name for c in res.checks if c.status == "failed")
                )
            results.append(res)
        results += unexported_results(manifest, wanted, require)
        results += required_results(manifest, require)
        if wanted is None:
            with step("files the exporter writes besides the artifacts (regenerated)", quiet):
                expected, derived = derived_checks(directory, manifest, ckpt, calibration, made)
            results.append(folder_result(manifest, directory, expected, derived))
    finally:
        made.close()
    inputs.info["exported_afresh"] = list(made.exported)

    budget_result = None
    if budget is not False:
        with step("budget (deploy model)", quiet):
            budget_result = budget_check(ckpt, budget)

    return VerifyReport(
        checkpoint={"path": str(ckpt.path), "sha256": ckpt.sha256, "form": ckpt.form, "arch": config.arch},
        artifact_dir=str(directory),
        manifest={k: manifest.get(k) for k in ("schema", "tinyio_export_version", "created_utc", "torch", "onnxruntime",
                                               "reference_inputs")},
        source=source, reference=reference, inputs=inputs.info, artifacts=results, budget=budget_result,
        seconds=time.perf_counter() - start,
    )
