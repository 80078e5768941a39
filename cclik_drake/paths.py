"""Where the project's files are: the bundled models, the shared motions and robots, caches."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "DEFAULT_MODEL_PATH",
    "PROJECT_ROOT",
    "ROBOT_DESCRIPTIONS_DIR",
    "cache_dir",
    "motions_dir",
    "robots_dir",
]

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""Root of the source checkout (the package is installed in editable mode)."""

DEFAULT_MODEL_PATH = PROJECT_ROOT / "models" / "sdf" / "asimo.sdf"
"""The ASIMO-proportioned humanoid shipped with the project."""

ROBOT_DESCRIPTIONS_DIR = PROJECT_ROOT / "models" / "robots"
"""The shipped robot descriptions (``<name>.yaml``, selected by ``--robot NAME``)."""


def motions_dir() -> Path:
    """Folder of real mocap clips: ``$CCLIK_MOTIONS_DIR`` or ``<project>/../shared/motions``.

    The folder may not exist (a user's fresh machine); callers check ``.is_dir()``.
    """
    env = os.environ.get("CCLIK_MOTIONS_DIR")
    if env:
        return Path(env).expanduser().resolve()
    return (PROJECT_ROOT.parent / "shared" / "motions").resolve()


def robots_dir() -> Path:
    """Folder of real robot models: ``$CCLIK_ROBOTS_DIR`` or ``<project>/../shared/robots``.

    The folder may not exist; the shipped H1/G1 descriptions then report it by name.
    """
    env = os.environ.get("CCLIK_ROBOTS_DIR")
    if env:
        return Path(env).expanduser().resolve()
    return (PROJECT_ROOT.parent / "shared" / "robots").resolve()


def cache_dir() -> Path:
    """The user cache folder of the package: ``$XDG_CACHE_HOME/cclik_drake`` (default
    ``~/.cache/cclik_drake``); created on first use by the callers that write to it."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "cclik_drake"
