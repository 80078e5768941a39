"""Where the project's files are: the bundled model and the shared motion clips."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DEFAULT_MODEL_PATH", "PROJECT_ROOT", "motions_dir"]

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""Root of the source checkout (the package is installed in editable mode)."""

DEFAULT_MODEL_PATH = PROJECT_ROOT / "models" / "sdf" / "asimo.sdf"
"""The ASIMO-proportioned humanoid shipped with the project."""


def motions_dir() -> Path:
    """Folder of real mocap clips: ``$CCLIK_MOTIONS_DIR`` or ``<project>/../shared/motions``.

    The folder may not exist (a user's fresh machine); callers check ``.is_dir()``.
    """
    env = os.environ.get("CCLIK_MOTIONS_DIR")
    if env:
        return Path(env).expanduser().resolve()
    return (PROJECT_ROOT.parent / "shared" / "motions").resolve()
