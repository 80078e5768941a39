"""Read any supported motion file, choosing the reader by extension."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.asf_amc import read_asf_amc
from cclik_drake.motion.bvh import read_bvh
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.deepmimic import read_deepmimic

__all__ = ["SUPPORTED_EXTENSIONS", "read_motion"]

SUPPORTED_EXTENSIONS: dict[str, str] = {
    ".bvh": "BVH",
    ".amc": "ASF/AMC (skeleton: asf=..., default <stem>.asf beside it)",
    ".txt": "DeepMimic motion (character: character=..., default humanoid3d_character.txt)",
    ".json": "DeepMimic motion",
}
"""Extensions :func:`read_motion` understands, with the format each stands for."""


def read_motion(path: str | PathLike[str], *, character: str | PathLike[str] | None = None,
                asf: str | PathLike[str] | None = None,
                unit_scale: float | None = None) -> MotionClip:
    """Read a motion clip, dispatching on the file extension.

    Args:
        path: ``.bvh``, ``.amc`` or DeepMimic ``.txt`` / ``.json``.
        character: DeepMimic character file (default: next to the motion).
        asf: ASF skeleton for an ``.amc`` (default: same stem, ``.asf``, same folder).
        unit_scale: BVH metres per file unit (``None``: auto-detect).

    Returns:
        World joint positions, z up, metres.

    Raises:
        InputFileError: The path is missing, a directory, empty, unreadable, malformed, or
            has an unsupported extension (the message lists the supported ones).
    """
    p = Path(path)
    if not p.exists():
        raise InputFileError(p, "no such file; expected a motion clip")
    if p.is_dir():
        raise InputFileError(p, "is a directory; expected a motion clip file")
    extension = p.suffix.lower()
    if extension == ".bvh":
        return read_bvh(p, unit_scale=unit_scale)
    if extension == ".amc":
        skeleton = Path(asf) if asf is not None else p.with_suffix(".asf")
        if asf is None and not skeleton.is_file():
            upper = p.with_suffix(".ASF")
            skeleton = upper if upper.is_file() else skeleton
        if not skeleton.is_file():
            raise InputFileError(skeleton, f"ASF skeleton for {p} not found; pass asf=...")
        return read_asf_amc(skeleton, p)
    if extension in (".txt", ".json"):
        return read_deepmimic(p, character)
    supported = ", ".join(f"{ext} ({what})" for ext, what in SUPPORTED_EXTENSIONS.items())
    raise InputFileError(p, f"unsupported motion extension {p.suffix or '(none)'!r}; "
                         f"supported: {supported}")
