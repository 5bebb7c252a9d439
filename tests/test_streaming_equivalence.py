"""An exported TinyIO streams (batch 1, sample by sample) to the same trajectory as the offline path.

The runtime's own tests prove it on hand-built ONNX graphs; this proves it on what our exporter writes
(DPAA's channel means are exported as MatMuls, because ONNX Runtime's ReduceMean differs by an ulp
between batch 1 and batch N, which compounds to ~1e-8 m over a few minutes).
"""
import numpy as np
import pytest
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint
from tinyio_export.data.simulate import simulate_dataset
from tinyio_export.export import export_artifacts
from tinyio_runtime import DeadReckoner, reckon_offline
from tinyio_runtime.io import read_recording

CONFIG = TinyIOConfig(stem_width=16, stage_widths=(16, 32, 64), stage_depths=(1, 2, 3), stage_strides=(2, 2, 2),
                      end_width=64, head_transition=16, head_fc=32)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("eq")
    (seq,) = simulate_dataset(root / "data", sequences=1, minutes=1.0, seed=5)
    ckpt = save_checkpoint(root / "m.pt", randomize_batchnorm(TinyIO(CONFIG)).eval())
    export_artifacts(ckpt, root / "out", formats=["onnx"], progress=False)
    return root / "out" / "tinyio.onnx", read_recording(seq)


def test_stream_sample_by_sample_equals_offline_batch(exported):
    model, rec = exported
    offline_t, offline = reckon_offline(model, rec.t, rec.gyro, rec.accel, rec.game_rv, rotor=rec.rotor)
    reckoner = DeadReckoner(model, rotor=rec.rotor)
    rows = [reckoner.push(rec.t[i], rec.gyro[i], rec.accel[i], rec.game_rv[i]) for i in range(len(rec))]
    streamed = np.concatenate([r for r in rows if len(r)])
    assert len(streamed) == len(offline) - 1 > 100
    np.testing.assert_array_equal(streamed[:, 0], offline_t[1:])
    assert np.abs(streamed[:, 1:] - offline[1:]).max() <= 1e-9
    assert np.abs(offline[-1]).max() > 0.01  # it went somewhere: the comparison is not of zeros


def test_push_many_batches_the_exported_model_and_gives_the_same_bits(exported):
    """The exported graph passes the reckoner's batch-invariance check, so push_many runs windows in batches;
    a phone's 1 s sensor FIFO (20 windows per call) and a whole file in one call equal push sample by sample."""
    model, rec = exported
    reckoner = DeadReckoner(model, rotor=rec.rotor)
    assert reckoner.batches_windows
    rows = [reckoner.push(rec.t[i], rec.gyro[i], rec.accel[i], rec.game_rv[i]) for i in range(len(rec))]
    by_sample = np.concatenate([r for r in rows if len(r)])
    for chunk in (200, len(rec)):
        reckoner.reset()
        parts = [reckoner.push_many(rec.t[i:i + chunk], rec.gyro[i:i + chunk], rec.accel[i:i + chunk],
                                    rec.game_rv[i:i + chunk]) for i in range(0, len(rec), chunk)]
        assert reckoner.stats.inference_calls < reckoner.stats.inferences / 5
        np.testing.assert_array_equal(np.concatenate(parts), by_sample)
