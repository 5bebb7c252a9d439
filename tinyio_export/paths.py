"""Where the bundled files live: `models/` beside the package (a clone or an editable install)."""
from __future__ import annotations

import os
from pathlib import Path

BUNDLED_CHECKPOINT_NAME = "tinyio_demo.pt"


def models_dir() -> Path:
    """The models folder; TINYIO_MODELS_DIR overrides it."""
    env = os.environ.get("TINYIO_MODELS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "models"


def bundled_checkpoint() -> Path:
    return models_dir() / "tinyio" / BUNDLED_CHECKPOINT_NAME


def budget_file(arch: str) -> Path:
    return models_dir() / arch / "budget.toml"


def bundled_data_dir() -> Path:
    """The bundled synthetic RoNIN-layout sequences (held out from training, used for calibration and checks)."""
    return models_dir() / "tinyio" / "data"
