"""``DIR/manifest.json`` (one entry per clip, rewritten atomically) and ``DIR/summary.md``.

Plain JSON and text, no Drake. The manifest is the batch's memory: a rerun skips a clip
whose entry is ``done`` with the same input hash and settings hash and whose outputs
exist.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from cclik_drake.atomic_io import atomic_write_text, json_safe
from cclik_drake.exceptions import ConfigError

__all__ = ["MANIFEST_FORMAT", "MANIFEST_NAME", "SUMMARY_NAME", "Manifest", "file_sha256",
           "settings_hash", "write_summary"]

MANIFEST_FORMAT = "cclik_drake.batch/1"
MANIFEST_NAME = "manifest.json"
SUMMARY_NAME = "summary.md"


def file_sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's content (streamed)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def settings_hash(settings: Mapping[str, Any]) -> str:
    """Hex SHA-256 of canonical JSON of ``settings``."""
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Manifest:
    """The entries of ``DIR/manifest.json``, keyed by the clip's input key.

    Args:
        out: The batch's output folder.
        header: Top-level fields (command, settings, ...) written with the entries.
    """

    def __init__(self, out: str | os.PathLike[str], header: Mapping[str, Any]) -> None:
        self.path = Path(out) / MANIFEST_NAME
        self.header = dict(header)
        self.entries: dict[str, dict[str, Any]] = {}
        # Encoded JSON of each entry, reused by write() until the entry is updated.
        self._encoded: dict[str, str] = {}

    def load(self) -> None:
        """Read the existing manifest, if any (its entries are kept and updated).

        Raises:
            ConfigError: The file exists but is not a readable batch manifest.
        """
        if not self.path.is_file():
            return
        try:
            data = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{self.path}: unreadable manifest ({exc}); remove it or "
                              "choose another --out") from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT \
                or not isinstance(data.get("clips"), list):
            raise ConfigError(f"{self.path}: not a {MANIFEST_FORMAT} manifest; remove it "
                              "or choose another --out")
        self.entries = {e["input"]: e for e in data["clips"]
                        if isinstance(e, dict) and isinstance(e.get("input"), str)}

    def is_current(self, key: str, sha256: str, settings_digest: str, out: Path) -> bool:
        """Whether clip ``key`` is done with this input hash and settings, outputs present."""
        entry = self.entries.get(key)
        if not entry or entry.get("status") != "done" or entry.get("sha256") != sha256 \
                or entry.get("settings_hash") != settings_digest:
            return False
        return all((out / name).is_file() for name in entry.get("outputs", []))

    def update(self, entry: dict[str, Any]) -> None:
        """Set one clip's entry and rewrite the file atomically."""
        self.entries[entry["input"]] = json_safe(entry)
        self._encoded.pop(entry["input"], None)
        self.write()

    def write(self) -> None:
        """Rewrite ``manifest.json`` atomically (entries sorted by input).

        One entry per line, encoded by json's C encoder (no ``indent``, which falls back
        to the pure-Python one): the rewrite after every clip stays cheap for thousands
        of clips.
        """
        head = {"format": MANIFEST_FORMAT, **json_safe(self.header),
                "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "counts": self.counts()}
        dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode
        lines = []
        for key in sorted(self.entries):
            line = self._encoded.get(key)
            if line is None:
                line = self._encoded[key] = dumps(self.entries[key])
            lines.append(line)
        text = dumps(head)[:-1] + ',"clips":[\n' + ",\n".join(lines) + "\n]}\n"
        atomic_write_text(self.path, text)

    def counts(self, keys: Iterable[str] | None = None) -> dict[str, int]:
        """Clips per status (of ``keys``, default all entries)."""
        chosen = self.entries.values() if keys is None else \
            [self.entries[k] for k in keys if k in self.entries]
        out = {"done": 0, "failed": 0}
        for entry in chosen:
            out[entry.get("status", "failed")] = out.get(entry.get("status", "failed"), 0) + 1
        return out


def _cm(x: float | None) -> str:
    return "" if x is None else f"{100 * x:.2f}"


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "" if x is None else format(x, fmt)


def write_summary(manifest: Manifest, keys: Iterable[str], out: str | os.PathLike[str],
                  *, command: str, interrupted: bool = False, elapsed_s: float | None = None
                  ) -> Path:
    """Write ``DIR/summary.md``: totals, the failed clips with their errors, one row a clip."""
    keys = sorted(keys)
    entries = [manifest.entries[k] for k in keys if k in manifest.entries]
    done = [e for e in entries if e.get("status") == "done"]
    failed = [e for e in entries if e.get("status") != "done"]
    motion_s = sum(e.get("duration_s") or 0.0 for e in done)
    wall_s = sum(e.get("wall_time_s") or 0.0 for e in entries)
    lines = ["# Batch retargeting summary", "", "```", command, "```", ""]
    state = "interrupted: " if interrupted else ""
    not_run = len(keys) - len(entries)
    lines.append(f"{state}{len(done)} of {len(keys)} clips done, {len(failed)} failed"
                 + (f", {not_run} not run" if not_run else "")
                 + f"; {motion_s:.1f} s of motion, {wall_s:.1f} s of worker time"
                 + (f", {elapsed_s:.1f} s elapsed" if elapsed_s is not None else "") + ".")
    lines.append("")
    if failed:
        lines += ["## Failed clips", ""]
        lines += [f"- `{e['input']}`: {e.get('error', '')}" for e in failed]
        lines.append("")
    lines += ["## Clips", "",
              "Clearance is the smallest signed distance over checked pairs and frames "
              "(negative: penetration); RMS is the task-descriptor deviation.", "",
              "| clip | status | frames | motion [s] | penetrating frames | "
              "min clearance [cm] | RMS deviation [cm] | wall [s] | output |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for e in entries:
        outputs = e.get("outputs") or []
        lines.append(
            f"| {e['input']} | {e.get('status', '')} | {e.get('frames', '') or ''} | "
            f"{_num(e.get('duration_s'), '.2f')} | "
            f"{'' if e.get('penetrating_frames') is None else e['penetrating_frames']} | "
            f"{_cm(e.get('min_clearance_m'))} | {_cm(e.get('rms_deviation_m'))} | "
            f"{_num(e.get('wall_time_s'))} | {outputs[0] if outputs else ''} |")
    path = Path(out) / SUMMARY_NAME
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
