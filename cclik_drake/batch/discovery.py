"""Which clips a batch retargets: INPUT files, folders (recursive) and globs.

Pure path logic, no Drake: :func:`discover_inputs` expands the command's INPUT arguments
into :class:`Clip` items, each with the output name that mirrors the input tree.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from cclik_drake.exceptions import ConfigError

__all__ = ["FOLDER_EXTENSIONS", "Clip", "discover_inputs", "is_character_file", "output_stems"]

FOLDER_EXTENSIONS: tuple[str, ...] = (".bvh", ".amc", ".txt")
"""Extensions picked up when searching a folder (DeepMimic ``.json`` only when named:
a folder of clips often holds other JSON files)."""


@dataclass(frozen=True)
class Clip:
    """One clip of a batch.

    Attributes:
        path: The motion file (absolute).
        key: Its path relative to the common root of the inputs, POSIX style
            (``cmu/02_05_punch_strike.bvh``): the manifest key and the output tree.
    """

    path: Path
    key: str

    def output_stem(self, collides: bool = False) -> str:
        """Relative output path without extension: the key minus the clip's extension
        (with it kept when two clips of a folder share a stem)."""
        key = PurePosixPath(self.key)
        return key.as_posix() if collides else key.with_suffix("").as_posix()


def is_character_file(path: Path) -> bool:
    """Whether ``path`` is a DeepMimic character (skeleton) file rather than a clip."""
    return path.suffix.lower() == ".txt" and "character" in path.stem.lower()


def _abs(path: str | os.PathLike[str]) -> Path:
    """Absolute path without resolving symlinks (a linked clip keeps its place)."""
    return Path(os.path.abspath(os.path.expanduser(path)))


def _folder_clips(folder: Path, skip: Path | None) -> list[Path]:
    found = []
    for root, dirs, files in os.walk(folder, followlinks=True):
        here = Path(root)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and (skip is None or _abs(here / d) != skip))
        for name in sorted(files):
            path = here / name
            if name.startswith(".") or path.suffix.lower() not in FOLDER_EXTENSIONS:
                continue
            if is_character_file(path) or not path.is_file():  # e.g. a named pipe
                continue
            found.append(path)
    return found


def _glob_root(pattern: str) -> Path:
    """The folder part of ``pattern`` before its first wildcard."""
    parts = Path(pattern).parts
    fixed = []
    for part in parts:
        if glob.has_magic(part):
            break
        fixed.append(part)
    return Path(*fixed) if fixed else Path(".")


def discover_inputs(inputs: list[str], *, exclude: str | os.PathLike[str] | None = None
                    ) -> list[Clip]:
    """Expand INPUT arguments into clips, sorted by key, without duplicates.

    A file is taken as given (any extension :func:`~cclik_drake.motion.reading.read_motion`
    reads, else it fails later as that clip's error); a folder is searched recursively for
    ``.bvh``, ``.amc`` and DeepMimic ``.txt`` (character files and hidden entries
    skipped); anything else is a glob (``**`` recursive). Keys are relative to the deepest
    folder common to all inputs (a folder input is its own root; a file's root is its
    folder; a glob's root is its part before the first wildcard).

    Args:
        inputs: The INPUT arguments.
        exclude: A folder never searched (the batch's output folder).

    Raises:
        ConfigError: An input that is neither a file, a folder nor a glob matching
            something, or no clip at all.
    """
    skip = _abs(exclude) if exclude is not None else None
    roots: list[Path] = []
    paths: list[Path] = []
    for text in inputs:
        item = Path(text).expanduser()
        if item.is_dir():
            roots.append(_abs(item))
            paths += [_abs(p) for p in _folder_clips(item, skip)]
        elif item.is_file():
            roots.append(_abs(item).parent)
            paths.append(_abs(item))
        elif glob.has_magic(text):
            matches = sorted(glob.glob(os.path.expanduser(text), recursive=True))
            files = []
            for match in matches:
                m = Path(match)
                if m.is_dir():
                    files += _folder_clips(m, skip)
                elif m.is_file() and not is_character_file(m):
                    files.append(m)
            if not files:
                raise ConfigError(f"INPUT {text!r}: the glob matches no motion file")
            roots.append(_abs(_glob_root(os.path.expanduser(text))))
            paths += [_abs(f) for f in files]
        else:
            raise ConfigError(f"INPUT {text!r}: no such file or folder (expected a motion "
                              f"file, a folder of clips or a glob)")
    if skip is not None:
        paths = [p for p in paths if skip not in p.parents]
    unique = sorted(set(paths))
    if not unique:
        raise ConfigError(f"no motion clips ({', '.join(FOLDER_EXTENSIONS)}) found in "
                          f"{', '.join(inputs)}")
    root = Path(os.path.commonpath([str(r) for r in roots]))
    clips = []
    for path in unique:
        try:
            key = path.relative_to(root).as_posix()
        except ValueError:  # cannot happen: every path lies under its root
            key = path.name
        clips.append(Clip(path=path, key=key))
    return sorted(clips, key=lambda c: c.key)


def output_stems(clips: list[Clip]) -> dict[str, str]:
    """Clip key -> relative output stem, unique (``a.bvh`` and ``a.txt`` keep extensions)."""
    counts: dict[str, int] = {}
    for clip in clips:
        stem = clip.output_stem()
        counts[stem] = counts.get(stem, 0) + 1
    return {clip.key: clip.output_stem(collides=counts[clip.output_stem()] > 1)
            for clip in clips}

