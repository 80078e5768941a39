"""The batch driver: discover clips, skip current ones, run the rest, keep the manifest.

The driver holds only small per-clip dicts (no run records): the workers write the
outputs (or, with ``gather``, return their bytes, written here at once), and the
manifest is rewritten atomically after every clip.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cclik_drake.atomic_io import atomic_write_bytes, check_output_path
from cclik_drake.batch.discovery import Clip, discover_inputs, output_stems
from cclik_drake.batch.exports import EXPORT_FORMATS, EXPORT_SUFFIXES
from cclik_drake.batch.manifest import (
    Manifest,
    file_sha256,
    settings_hash,
    write_summary,
)
from cclik_drake.batch.worker import RUN_SUFFIX, sweep_temporaries
from cclik_drake.exceptions import ConfigError

__all__ = ["BatchOptions", "BatchResult", "batch_settings", "run_batch"]

_log = logging.getLogger(__name__)

DEFAULT_CLIPS_PER_WORKER = 16
"""Clips a worker process retargets before it is replaced (flat memory)."""


@dataclass
class BatchOptions:
    """What :func:`run_batch` does."""

    # INPUT arguments: files, folders (recursive) and globs.
    inputs: list[str]
    # Output folder (mirrors the input tree; manifest.json, summary.md).
    out: Path
    # The scenario every clip runs (its motion is replaced per clip).
    scenario: Any
    # Export formats besides RUN.npz (subset of EXPORT_FORMATS).
    exports: tuple[str, ...] = ()
    # Local worker processes (None: all cores); ignored with `ray`.
    workers: int | None = None
    # Ray address; None runs locally.
    ray: str | None = None
    # Ray: return outputs to the driver instead of writing to a shared path.
    gather: bool = False
    # Clips per worker process before it is replaced.
    clips_per_worker: int = DEFAULT_CLIPS_PER_WORKER
    # Show a progress bar on stderr.
    progress: bool = False
    # The command line (top of summary.md, manifest).
    command: str = ""
    # Options as given (recorded per clip; part of the settings hash).
    given: dict[str, Any] = field(default_factory=dict)


@dataclass
class BatchResult:
    """What :func:`run_batch` did (counts over this run's clips)."""

    manifest_path: Path
    summary_path: Path
    clips: int
    done: int
    failed: int
    skipped: int
    redone: int
    failed_clips: list[tuple[str, str]]
    interrupted: bool = False
    elapsed_s: float = 0.0
    backend: dict[str, Any] = field(default_factory=dict)
    # Per-clip (key, wall_time_s, duration_s) of the clips run now (for throughput).
    timings: list[tuple[str, float, float]] = field(default_factory=list)


def batch_settings(options: BatchOptions) -> tuple[dict[str, Any], str]:
    """The settings that decide a clip's outputs, and their hash.

    Everything of the resolved scenario except the motion, the export formats and the
    robot model file's content hash (so editing the model redoes the clips).
    """
    from cclik_drake.model import resolve_model_path
    from cclik_drake.scenario import scenario_to_dict

    full = scenario_to_dict(options.scenario)
    full.pop("motion", None)
    model = resolve_model_path(options.scenario.model)
    full_settings = {"scenario": full, "exports": sorted(options.exports),
                     "model_sha256": file_sha256(model) if model.is_file() else None}
    return full_settings, settings_hash(full_settings)


def _compact(options: BatchOptions, digest: str) -> dict[str, Any]:
    s = options.scenario
    return {"method": s.clik.method.name, "tasks": list(s.clik.resolved_task_names()),
            "model": str(s.model or "default"), "servo": bool(s.servo.enabled),
            "exports": list(options.exports), **options.given, "hash": digest}


def _validate(options: BatchOptions) -> None:
    unknown = [e for e in options.exports if e not in EXPORT_FORMATS]
    if unknown:
        raise ConfigError(f"--export {unknown[0]!r}: choose from {', '.join(EXPORT_FORMATS)}")
    if options.workers is not None and options.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {options.workers}")
    if options.clips_per_worker < 1:
        raise ConfigError(f"--clips-per-worker must be >= 1, got {options.clips_per_worker}")
    if options.gather and not options.ray:
        raise ConfigError("--gather needs --ray (local workers write the outputs directly)")
    out = Path(options.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is not a folder")
    check_output_path(out / "manifest.json")
    options.scenario.validate()


def _outputs(stem: str, exports: tuple[str, ...]) -> list[str]:
    return [stem + RUN_SUFFIX] + [stem + EXPORT_SUFFIXES[e] for e in exports]


def _payload(clip: Clip, scenario) -> dict[str, bytes]:
    """The clip's bytes (and its DeepMimic character beside it) for a gathered task."""
    files = {clip.path.name: clip.path.read_bytes()}
    if clip.path.suffix.lower() == ".txt" and not scenario.character:
        character = clip.path.with_name("humanoid3d_character.txt")
        if character.is_file():
            files[character.name] = character.read_bytes()
    return files


def run_batch(options: BatchOptions) -> BatchResult:
    """Retarget every clip of ``options.inputs`` not already current in the manifest.

    Raises:
        ConfigError: Bad options or inputs, an unreadable manifest, no Ray for ``ray``.
        KeyboardInterrupt: Ctrl-C (or SIGTERM); the manifest and summary are written
            first, running workers stopped, and their temporaries removed.
    """
    _validate(options)
    out = Path(options.out)
    clips = discover_inputs(options.inputs, exclude=out)
    stems = output_stems(clips)
    full_settings, digest = batch_settings(options)
    compact = _compact(options, digest)
    if options.ray:
        from cclik_drake.batch.ray_backend import import_ray

        import_ray()  # a missing extra is a usage error before any work
    out.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(out)  # left by a killed earlier run

    manifest = Manifest(out, {"command": options.command, "settings": full_settings,
                              "settings_hash": digest})
    manifest.load()
    todo: list[tuple[Clip, str]] = []
    hashes: dict[str, str] = {}
    skipped = 0
    for clip in clips:
        try:
            sha = file_sha256(clip.path)
        except OSError as exc:
            manifest.entries[clip.key] = {
                "input": clip.key, "input_path": str(clip.path), "sha256": None,
                "settings": compact, "settings_hash": digest, "status": "failed",
                "outputs": [], "error": f"{clip.path}: cannot read: {exc.strerror or exc}"}
            continue
        hashes[clip.key] = sha
        if manifest.is_current(clip.key, sha, digest, out):
            skipped += 1
            continue
        todo.append((clip, sha))
    manifest.write()
    # Longest first (file size as the proxy): the last clips to finish are then short
    # ones, so the slots idle less at the end of the batch.
    todo.sort(key=lambda item: _size(item[0].path), reverse=True)

    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="clip", desc="batch", disable=not options.progress,
               dynamic_ncols=True, file=sys.stderr)
    counts = {"done": 0, "failed": 0}
    timings: list[tuple[str, float, float]] = []

    def jobs() -> Iterator[dict[str, Any]]:
        for clip, _ in todo:
            stem = stems[clip.key]
            job = {"key": clip.key, "path": str(clip.path), "scenario": options.scenario,
                   "stem": str(out / stem), "exports": list(options.exports),
                   "gather": options.gather}
            if options.gather:
                job["payload"] = _payload(clip, options.scenario)
            yield job

    def on_result(job: dict[str, Any], result: dict[str, Any]) -> None:
        key = job["key"]
        stem = stems[key]
        outputs = _outputs(stem, options.exports)
        if result.get("status") == "done" and result.get("files") is not None:
            try:
                for suffix, data in result.pop("files").items():
                    atomic_write_bytes(out / (stem + suffix), data)
            except OSError as exc:
                result.update(status="failed", error=str(exc))
        entry = {"input": key, "input_path": job["path"], "sha256": hashes.get(key),
                 "settings": compact, "settings_hash": digest,
                 "status": result.get("status", "failed"),
                 "outputs": outputs if result.get("status") == "done" else [],
                 "frames": result.get("frames"), "duration_s": result.get("duration_s"),
                 "penetrating_frames": result.get("penetrating_frames"),
                 "min_clearance_m": result.get("min_clearance_m"),
                 "min_clearance_pair": result.get("min_clearance_pair"),
                 "rms_deviation_m": result.get("rms_deviation_m"),
                 "wall_time_s": result.get("wall_time_s"),
                 "host": result.get("host"), "pid": result.get("pid"),
                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if entry["status"] != "done":
            entry["error"] = result.get("error") or "failed"
            _log.info("%s failed: %s", key, entry["error"])
        else:
            timings.append((key, float(result.get("wall_time_s") or 0.0),
                            float(result.get("duration_s") or 0.0)))
        manifest.update(entry)
        counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        bar.set_postfix_str(f"done {counts['done']}, failed {counts['failed']}")
        bar.update()

    def on_abort(job: dict[str, Any]) -> None:
        stem = out / stems[job["key"]]
        sweep_temporaries(stem.parent, [Path(p).name for p in
                                        _outputs(stem.name, options.exports)])

    started = time.perf_counter()
    interrupted = False
    backend: dict[str, Any] = {}
    import signal
    import threading

    previous_term = None
    if threading.current_thread() is threading.main_thread():
        previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if options.ray:
            from cclik_drake.batch.ray_backend import run_ray

            backend = {"kind": "ray", "address": options.ray, "gather": options.gather}
            backend.update(run_ray(jobs(), address=options.ray,
                                   clips_per_worker=options.clips_per_worker,
                                   on_result=on_result, on_abort=on_abort))
        else:
            from cclik_drake.batch.pool import run_local

            workers = options.workers or os.cpu_count() or 1
            workers = max(1, min(workers, len(todo) or 1))
            backend = {"kind": "local", "workers": workers}
            run_local(jobs(), workers=workers, clips_per_worker=options.clips_per_worker,
                      on_result=on_result, on_abort=on_abort)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
        bar.close()
    elapsed = time.perf_counter() - started
    keys = [c.key for c in clips]
    summary = write_summary(manifest, keys, out, command=options.command,
                            interrupted=interrupted, elapsed_s=elapsed)
    manifest.write()
    final = manifest.counts(keys)
    failed = [(k, manifest.entries[k].get("error", "")) for k in keys
              if k in manifest.entries and manifest.entries[k].get("status") != "done"]
    result = BatchResult(manifest_path=manifest.path, summary_path=summary, clips=len(clips),
                         done=final.get("done", 0), failed=len(failed), skipped=skipped,
                         redone=counts["done"] + counts["failed"], failed_clips=failed,
                         interrupted=interrupted, elapsed_s=elapsed, backend=backend,
                         timings=timings)
    return result


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt

