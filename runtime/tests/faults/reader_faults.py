"""Helpers and fixtures of the runtime's fault suite (imported by name: a conftest.py here would shadow the
tests' own `conftest` module): small models and recordings at chosen rates and time units."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the runtime tests' onnx_models helper

from onnx_models import conv_model  # noqa: E402

from tinyio_runtime import frames  # noqa: E402

META = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200",
        "tinyio.channels": "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z",
        "tinyio.frame": "gravity_aligned_game_rv"}
INFO = {"imu_init_gyro_bias": [0.0, 0.0, 0.0], "imu_acce_scale": 1.0, "imu_acce_bias": 0.0,
        "start_calibration": [1.0, 0.0, 0.0, 0.0], "start_frame": 0}
REAL_DATA = Path(__file__).resolve().parents[4] / "shared" / "data" / "indoor-location-2020"


def walk(seconds=20.0, rate=200.0, jitter=0.0, seed=0, t0=50.0):
    """A walk on a circle with a rocking phone: (t, gyro, accel, game_rv, tango_ori, tango_pos)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = t0 + np.arange(n) / rate
    if jitter:
        t = t + np.concatenate([[0.0], rng.uniform(-jitter, jitter, n - 1) / rate])
    s = t - t0
    q = frames.quat_mul(frames.yaw_quat(0.1 * s), frames.quat_from_axis_angle(np.array([1.0, 0, 0]),
                                                                             0.2 * np.sin(1.3 * s)))
    gyro = np.stack([0.26 * np.cos(1.3 * s), 0.02 * np.sin(s), 0.1 + 0 * s], 1)
    aw = np.stack([0.5 * np.sin(11.3 * s), 0.4 * np.cos(11.3 * s), 1.2 * np.sin(11.3 * s + 1) + 9.81], 1)
    accel = frames.quat_rotate(frames.quat_conj(q), aw)
    pos = np.stack([10 * np.cos(0.1 * s), 10 * np.sin(0.1 * s), np.zeros(n)], 1)
    return t, gyro, accel, q, q, pos


def write_walk(folder, seconds=20.0, rate=200.0, jitter=0.0, time_scale=1.0, pose=True, info=None):
    """A RoNIN-layout sequence folder of :func:`walk`; ``pose=False`` writes RoNIN's IMU-only layout."""
    import json

    import h5py

    t, g, a, q, ori, pos = walk(seconds, rate, jitter)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / "data.hdf5", "w") as f:
        f.create_dataset("synced/time", data=t * time_scale)
        f.create_dataset("synced/gyro_uncalib", data=g)
        f.create_dataset("synced/acce", data=a)
        f.create_dataset("synced/game_rv", data=q)
        if pose:
            f.create_dataset("pose/tango_pos", data=pos)
            f.create_dataset("pose/tango_ori", data=ori)
    (folder / "info.json").write_text(json.dumps(dict(INFO, **(info or {}))))
    return folder


@pytest.fixture(scope="session")
def model(tmp_path_factory):
    """The runtime tests' conv model (window 200, step 10, 200 Hz metadata)."""
    return conv_model(tmp_path_factory.mktemp("model") / "model.onnx", META)
