"""tinyio-export: from a trained TinyIO checkpoint to verified phone artifacts.

The pipeline, top to bottom: `nets` (architectures) -> `checkpoint`, `reparam` -> `export`, `quantize`,
`profile`, `verify` -> `pipeline` (the deploy job) -> `cli`. The torch-free runtime is `tinyio_runtime`.
"""
from ._version import __version__
from .checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from .nets import RResNet, RResNetConfig, TinyIO, TinyIOConfig, build_model
from .profile import Profile
from .profile import profile_model as profile
from .reparam import reparameterize
from .verify import VerifyReport, verify

__all__ = [
    "__version__", "Checkpoint", "CheckpointError", "load_checkpoint", "save_checkpoint", "TinyIO", "TinyIOConfig",
    "RResNet", "RResNetConfig", "build_model", "reparameterize", "profile", "Profile",
    "verify", "VerifyReport",
]
