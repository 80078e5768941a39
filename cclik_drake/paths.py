"""Where the project's files are: the bundled models and robot descriptions, the shipped
scenarios, the shared motions and robots, caches.

A wheel carries a copy of the top-level ``models/`` and ``diagrams/*.yaml`` as
``cclik_drake/_data/`` (see ``setup.py``); a source checkout (editable install) has none
and reads the top-level folders themselves. :data:`DATA_ROOT` is whichever applies.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "DATA_ROOT",
    "DEFAULT_MODEL_PATH",
    "MODELS_DIR",
    "PROJECT_ROOT",
    "ROBOT_DESCRIPTIONS_DIR",
    "cache_dir",
    "motions_dir",
    "resolve_data_path",
    "robots_dir",
]

_PACKAGE_DIR = Path(__file__).resolve().parent

PROJECT_ROOT = _PACKAGE_DIR.parent
"""Root of the source checkout (for an editable install; ``site-packages`` otherwise)."""

_INSTALLED_DATA = _PACKAGE_DIR / "_data"

DATA_ROOT = _INSTALLED_DATA if _INSTALLED_DATA.is_dir() else PROJECT_ROOT
"""Folder holding ``models/`` and ``diagrams/``: the installed copy, else the checkout."""

MODELS_DIR = DATA_ROOT / "models"
"""The shipped robot models (``sdf/asimo.sdf`` and whatever else lives in ``models/``)."""

DEFAULT_MODEL_PATH = MODELS_DIR / "sdf" / "asimo.sdf"
"""The ASIMO-proportioned humanoid shipped with the project."""

ROBOT_DESCRIPTIONS_DIR = MODELS_DIR / "robots"
"""The shipped robot descriptions (``<name>.yaml``, selected by ``--robot NAME``)."""


def resolve_data_path(path: str | Path) -> Path:
    """``path`` as given, or, when it is relative and absent, the shipped file of that name.

    So ``models/sdf/asimo.sdf`` or ``diagrams/default.yaml`` work from any folder, with a
    source checkout or an installed package alike; a file of that name in the working
    folder comes first.
    """
    path = Path(path).expanduser()
    if not path.is_absolute() and not path.exists():
        candidate = DATA_ROOT / path
        if candidate.exists():
            return candidate
    return path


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
