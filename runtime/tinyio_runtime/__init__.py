"""tinyio_runtime: on-device-style runtime for the TinyIO inertial-odometry CNN.

Depends only on the standard library, numpy and onnxruntime (h5py, lazily,
for reading RoNIN ``.hdf5`` sequences).

Modules: ``frames`` (quaternions, global frame), ``metrics`` (ATE/RTE/PDE,
trajectory reconstruction), ``ronin`` (RoNIN sequence reader/writer).
"""

__version__ = "0.1.0"

from .frames import (  # noqa: F401
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_slerp,
    quat_yaw,
    ronin_init_rotor,
    to_global_frame,
    yaw_quat,
)
from .metrics import (  # noqa: F401
    ate,
    interpolate_positions,
    pde,
    ronin_trajectory,
    rte,
    stream_trajectory,
    trajectory_metrics,
)
from .ronin import (  # noqa: F401
    RoninSequence,
    SequenceFormatError,
    list_sequences,
    load_sequence,
    load_sequences,
    make_windows,
    window_starts,
    write_sequence,
)

