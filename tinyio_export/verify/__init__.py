"""`verify`: does every exported artifact still compute what the trained checkpoint computes? Made for CI.

The folder, manifest included, is a claim: whoever can change a file can rehash it. So everything that can be
derived from the checkpoint is derived again and compared by content (`recompute`, `compare`): each artifact
against a fresh export, every `tinyio.*` metadata key, the reference inputs, the operator config, the
conformance kit and the list of files the exporter writes; and the artifacts run on windows drawn for each run
at the batch sizes a phone and the reckoner use. docs/ci.md says what a PASS proves and what it cannot.

For a checkpoint and an export folder (its manifest.json), checked in this order:

* **checkpoint**: the checkpoint's sha256 (and config) equal the manifest's `source_checkpoint`;
* per artifact of the manifest, each run in its own runtime (`util.runners.load_runner`):
  1. **file**: the file exists and its sha256 equals the manifest's (a file changed after export fails);
  1b. **contents**: precision (from the weights its weight-bearing ops read), input shape, graph form and every
     `tinyio.*` metadata key read from the file (`artifact_contents`) match the manifest entry, the exporter's
     slot (file names follow the checkpoint's architecture: tinyio.*, rresnet.*) and the exporter's metadata;
  1c. **structure**: the file against a fresh export of its format from the checkpoint (`recompute`);
  2. **tensors**: velocities on a fixed, seeded input set against the checkpoint's model in eval mode, in
     float32 (what is judged) and float64 (reported, to tell export error from float32 rounding). The
     set: windows of real sequences (seeded sample plus the windows holding each channel's extremes) and
     edge cases (zeros, accelerometer saturated at +-16 g, gyro at +-2000 deg/s, step changes). Real
     windows are judged by max |dv| <= tol (fp32 1e-4, fp16 1e-2; int8 by the median, p90 and max of its
     per-window error, `verify_rules`); edge cases,
     whose outputs can be large, by |dv| <= tol * (1 + |v_ref|) for fp32/fp16, int8 edge cases are
     reported only (saturated inputs are clipped by int8 quantization by design). Any non-finite output fails;
  2b. **batches**: windows drawn for this run (real, still phone, edge cases; the seed is in the report) at
     batch 1, 2 and the reckoner's chunk, judged as the tensor check judges;
  3. **trajectories**: RoNIN reconstruction (`evaluate.evaluate_sequences`) on a few minutes of
     sequences; ATE, RTE, PDE beside the reference's; the mean-ATE change in percent must stay within
     the artifact's bound, either way (fp32 0.1 %, fp16 1 %, int8 5 %; a manifest may only tighten a bound).
     See docs/ci.md for the reasoning behind the numbers;
* **export**: every required format (`--require`, default DEFAULT_REQUIRED) is in the manifest, and it
  lists at least one artifact; **files** (`folder`): `files` lists exactly what the exporter writes for these
  artifacts, every other file is named; **reference_inputs**, **operator_config**, **conformance_kit**
  (`folder`): regenerated and compared by content;
* **budget**: params, FLOPs and peak memory of the deploy model (reparameterized checkpoint) against
  models/<arch>/budget.toml.

Artifacts the manifest lists as failed fail here too; skipped ones are reported as skipped.
"""
from __future__ import annotations

from .job import verify
from .manifest import MANIFEST_NAME, VerifyInputError, read_manifest, required_formats
from .results import ArtifactResult, BudgetResult, Check, VerifyReport

__all__ = ["verify", "VerifyReport", "ArtifactResult", "BudgetResult", "Check", "VerifyInputError", "MANIFEST_NAME",
           "read_manifest", "required_formats"]
