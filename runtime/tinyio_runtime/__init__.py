"""tinyio_runtime: on-device-style runtime for the TinyIO inertial-odometry CNN.

Depends only on the standard library, numpy and onnxruntime (h5py, lazily,
for reading RoNIN ``.hdf5`` sequences).

Modules: ``frames`` (quaternions, global frame), ``metrics`` (ATE/RTE/PDE,
trajectory reconstruction), ``ronin`` (RoNIN sequence reader/writer).
"""

__version__ = "0.1.0"

from .android import find_android_logs, read_android_log  # noqa: E402,F401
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
from .io import (  # noqa: E402,F401
    Recording,
    RecordingError,
    read_recording,
    read_trajectory_csv,
    write_recording_csv,
    write_trajectory_csv,
)
from .metrics import (  # noqa: F401
    align_2d,
    ate,
    interpolate_positions,
    pde,
    ronin_trajectory,
    rte,
    stream_trajectory,
    trajectory_metrics,
    waypoint_metrics,
)

# DeadReckoner: added here by the streaming-runtime module (e.g. `from .reckoner import DeadReckoner`).
from .model import ModelInfo, ModelMetadataError, load_session, read_model_info, run_windows  # noqa: E402,F401
from .reckoner import (  # noqa: E402,F401
    DeadReckoner,
    ReckonerStats,
    grid_segments,
    model_features,
    model_windows,
    reckon_offline,
    to_model_frame,
)
from .resample import StreamResampler, resample  # noqa: E402,F401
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
