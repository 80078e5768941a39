"""Error types of cclik_drake: one root, specific subclasses with one-line messages."""

from __future__ import annotations

from os import PathLike

__all__ = [
    "CclikError",
    "ConfigError",
    "InputFileError",
    "JointMapError",
    "ModelError",
    "OutputFileError",
]


class CclikError(Exception):
    """Root of every error this package raises on purpose.

    The command line prints ``str(error)`` as a single line and exits with code 2.
    """


class InputFileError(CclikError):
    """A user-supplied file is missing, unreadable or malformed.

    Args:
        path: The offending file.
        message: What was expected (one line, no trailing period needed).
        line: 1-based line number, if known.
        field: Name of the offending field or section, if known.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        message: str,
        *,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = str(path)
        self.line = line
        self.field = field
        self.message = message
        where = self.path if line is None else f"{self.path}:{line}"
        if field is not None:
            where = f"{where} [{field}]"
        super().__init__(f"{where}: {message}")


class ConfigError(CclikError):
    """A configuration value (scenario, method parameters, CLI option) is invalid."""


class ModelError(CclikError):
    """The robot model cannot be loaded or lacks a required element."""


class JointMapError(CclikError):
    """A joint map names joints that the motion's skeleton does not have."""


class OutputFileError(CclikError, OSError):
    """An output file cannot be written (its folder is a file, it is a folder, disk full).

    Also an ``OSError``, so code catching the original write error still catches it.

    Args:
        path: The file that was to be written.
        message: What went wrong and what was expected (one line).
    """

    def __init__(self, path: str | PathLike[str], message: str) -> None:
        self.path = str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}")

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"
