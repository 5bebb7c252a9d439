"""The bundled checkpoint on real phone walks it was never trained on: floor F4 of the Indoor Location
Competition 2.0 data (docs/training.md), through the same runtime input path as `tinyio-export evaluate --data`.
Skipped where the shared data is not beside the clone (TINYIO_INDOOR_DATA points at it elsewhere)."""
import os
from pathlib import Path

import numpy as np
import pytest

from tinyio_export.evaluate import predictor_for
from tinyio_export.evaluate_recordings import evaluate_recordings
from tinyio_export.paths import bundled_checkpoint

SHARED = Path(os.environ.get("TINYIO_INDOOR_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"
                             / "indoor-location-2020"))
WALKS = 12  # the first walks of the held-out floor in name order: enough for a median, a minute on 2 cores


def test_bundled_model_covers_the_true_distance_on_a_held_out_real_floor():
    walks = sorted((SHARED / "site1" / "F4").glob("*.txt*"))[:WALKS]
    if not walks:
        pytest.skip(f"real walks not available ({SHARED}): set TINYIO_INDOOR_DATA to a folder holding "
                    f"site1/F4/<walk>.txt.gz, the Indoor Location Competition 2.0 sample data "
                    f"(github.com/location-competition/indoor-location-competition-20, "
                    f"data/site1/F4/path_data_files/*.txt, each gzipped)")
    predict, _source, window, rate = predictor_for(bundled_checkpoint(), threads=1, step=10)
    result = evaluate_recordings(predict, walks, window, 10, rate)
    scored = [w["metrics"] for w in result["walks"] if w["metrics"] is not None]
    assert len(scored) >= WALKS // 2 and not result["skipped"]
    ratios = np.array([m["path_length_ratio"] for m in scored])
    errors = np.array([m["error_ratio"] for m in scored])
    # the bar: the true distance (the previous simulator-only default covered 0.38 of it), a waypoint error
    # at most half of standing still's, and better than standing still on every walk
    assert 0.9 <= float(np.median(ratios)) <= 1.1, ratios.round(3)
    assert float(np.median(errors)) <= 0.5, errors.round(3)
    assert (errors < 1.0).all(), errors.round(3)
