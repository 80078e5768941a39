"""Batch throughput: 1 worker, 2 workers and a local 2-CPU Ray cluster on the same clips.

``python -m cclik_drake.batch.throughput --out benchmarks`` retargets every clip of the
shared motions folder three times (outputs in a scratch folder, deleted afterwards) and
writes ``OUT/batch_throughput.json`` and ``OUT/BATCH_THROUGHPUT.md``: clips per hour,
seconds of motion retargeted per second, scaling efficiency against one worker, the
per-task overhead (slot time not spent in the clip's own run), Ray's empty-task round
trip, the per-clip fixed cost and per-second cost (a line fit of wall time against clip
length), the driver's manifest rewrite time, and a 40 h-library estimate on N nodes.
``--end`` / ``--clips`` make quick runs.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cclik_drake.atomic_io import atomic_write_text

__all__ = ["estimate_library", "main", "measure"]

FORMAT = "cclik_drake.batch_throughput/1"
LIBRARY_HOURS = 40.0
NODE_COUNTS = (1, 2, 4, 8, 16, 32, 64)
CORES_PER_NODE = 32  # a typical cluster node, for the estimate table


def _clips(motions: Path, pattern: str | None, into: Path) -> list[str]:
    """Link the chosen clips (and DeepMimic character files) into ``into``."""
    from cclik_drake.batch.discovery import discover_inputs, is_character_file

    chosen = []
    for clip in discover_inputs([str(motions)]):
        if pattern and not (fnmatch.fnmatch(clip.key, pattern)
                            or fnmatch.fnmatch(clip.path.name, pattern)):
            continue
        target = into / clip.key
        target.parent.mkdir(parents=True, exist_ok=True)
        target.symlink_to(clip.path)
        chosen.append(clip.key)
    for character in motions.rglob("*.txt"):
        if is_character_file(character):
            target = into / character.relative_to(motions)
            if target.parent.is_dir() and not target.exists():
                target.symlink_to(character)
    return chosen


def _run(inputs: Path, out: Path, *, end: float | None, workers: int | None = None,
         ray: str | None = None) -> dict[str, Any]:
    from cclik_drake.batch.runner import BatchOptions, run_batch
    from cclik_drake.scenario import Scenario

    scenario = Scenario()
    if end is not None:
        scenario.reference.end = end
    options = BatchOptions(inputs=[str(inputs)], out=out, scenario=scenario, workers=workers,
                           ray=ray, progress=sys.stderr.isatty())
    result = run_batch(options)
    walls = [w for _, w, _ in result.timings]
    motion = [d for _, _, d in result.timings]
    slots = result.backend.get("cpus") or result.backend.get("workers") or 1
    n = max(1, result.done + result.failed)
    return {
        "backend": result.backend, "slots": slots, "clips": result.clips,
        "done": result.done, "failed": result.failed, "elapsed_s": result.elapsed_s,
        "task_wall_s": float(sum(walls)), "motion_s": float(sum(motion)),
        "clips_per_hour": 3600.0 * result.done / result.elapsed_s,
        "motion_s_per_s": float(sum(motion)) / result.elapsed_s,
        "overhead_per_task_s": (result.elapsed_s * slots - float(sum(walls))) / n,
        "per_clip": [{"clip": k, "wall_s": w, "motion_s": d} for k, w, d in result.timings],
    }


def _manifest_write_s(entries: int = 2500) -> float:
    """Time of one manifest rewrite holding ``entries`` clips [s] (the driver's cost)."""
    from cclik_drake.batch.manifest import Manifest

    with tempfile.TemporaryDirectory() as scratch:
        manifest = Manifest(scratch, {"command": "x"})
        for k in range(entries):
            manifest.entries[f"clip{k:05d}.bvh"] = {
                "input": f"clip{k:05d}.bvh", "sha256": "0" * 64, "settings_hash": "0" * 64,
                "settings": {"method": "hybrid", "tasks": list(range(8))},
                "status": "done", "outputs": [f"clip{k:05d}.npz"], "frames": 2000,
                "wall_time_s": 12.3, "rms_deviation_m": 0.01, "min_clearance_m": 0.02}
        manifest.write()
        started = time.perf_counter()
        for k in range(5):  # as in a batch: one entry changed, then the rewrite
            manifest.update(dict(manifest.entries[f"clip{k:05d}.bvh"], wall_time_s=1.0))
        return (time.perf_counter() - started) / 5


def measure(motions: Path, *, end: float | None = None, pattern: str | None = None,
            ray: bool = True) -> dict[str, Any]:
    """Run the three configurations and return the JSON document."""
    data: dict[str, Any] = {
        "format": FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(),
                    "load_average_start": os.getloadavg()[0]},
        "options": {"motions": str(motions), "end": end, "clips": pattern}, "runs": {}}
    with tempfile.TemporaryDirectory(prefix="cclik-throughput-") as scratch:
        root = Path(scratch)
        inputs = root / "in"
        data["clip_names"] = _clips(motions, pattern, inputs)
        if not data["clip_names"]:
            raise SystemExit(f"no clips in {motions}" + (f" matching {pattern}" if pattern
                                                        else ""))
        for name, workers in (("local_1", 1), ("local_2", 2)):
            data["runs"][name] = _run(inputs, root / name, end=end, workers=workers)
            shutil.rmtree(root / name)
        if ray:
            try:
                import ray as _  # noqa: F401
            except ImportError:
                data["ray_skipped"] = "ray is not installed (pip install 'cclik-drake[ray]')"
            else:
                from cclik_drake.batch.ray_backend import ray_task_round_trip
                from cclik_drake.batch.ray_cluster import LocalRayCluster

                started = time.perf_counter()
                with LocalRayCluster(num_cpus=2) as address:
                    data["ray_cluster_start_s"] = time.perf_counter() - started
                    data["ray_noop_round_trip_s"] = ray_task_round_trip(address)
                    data["runs"]["ray_2"] = _run(inputs, root / "ray_2", end=end, ray=address)
    data["machine"]["load_average_end"] = os.getloadavg()[0]
    data["manifest_write_s_2500_clips"] = _manifest_write_s()
    one = data["runs"]["local_1"]
    for run in data["runs"].values():
        run["scaling_efficiency"] = (run["motion_s_per_s"] / one["motion_s_per_s"]) \
            / run["slots"]
    per_clip = one["per_clip"]
    lengths = [c["motion_s"] for c in per_clip]
    if len(lengths) >= 3 and np.ptp(lengths) > 0.5 * np.mean(lengths):  # a meaningful fit
        slope, intercept = np.polyfit([c["motion_s"] for c in per_clip],
                                      [c["wall_s"] for c in per_clip], 1)
        data["cost_model"] = {"fixed_s_per_clip": float(intercept),
                              "wall_s_per_motion_s": float(slope)}
    if "ray_2" in data["runs"]:
        data["ray_extra_overhead_per_task_s"] = (
            data["runs"]["ray_2"]["overhead_per_task_s"]
            - data["runs"]["local_2"]["overhead_per_task_s"])
    data["library_estimate"] = estimate_library(data)
    return data


def estimate_library(data: dict[str, Any], hours: float = LIBRARY_HOURS,
                     cores_per_node: int = CORES_PER_NODE) -> list[dict[str, Any]]:
    """Hours to retarget a ``hours``-long library on N nodes of ``cores_per_node`` cores.

    One core's rate is the 1-worker motion rate; N x C cores multiply it by the measured
    2-slot scaling efficiency (Ray's when measured), and the driver's manifest rewrite
    bounds the clip rate (one rewrite per clip).
    """
    runs = data["runs"]
    rate1 = runs["local_1"]["motion_s_per_s"]
    scaled = runs.get("ray_2") or runs["local_2"]
    eff = min(1.0, scaled["scaling_efficiency"])
    clip_s = np.mean([c["motion_s"] for c in runs["local_1"]["per_clip"]]) or 1.0
    write_s = data.get("manifest_write_s_2500_clips", 0.0)
    rows = []
    for nodes in NODE_COUNTS:
        cores = nodes * cores_per_node
        compute_h = hours * 3600 / (rate1 * cores * eff) / 3600
        clips = hours * 3600 / clip_s
        driver_h = clips * write_s / 3600
        rows.append({"nodes": nodes, "cores": cores, "compute_h": compute_h,
                     "driver_h": driver_h, "hours": max(compute_h, driver_h)})
    return rows


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "n/a" if x is None else format(x, fmt)


def write_markdown(data: dict[str, Any], path: Path) -> None:
    """``BATCH_THROUGHPUT.md`` from the JSON document."""
    lines = ["# Batch throughput (generated by `python -m cclik_drake.batch.throughput`)", "",
             f"{len(data['clip_names'])} clips"
             + (f", each cut at {data['options']['end']} s" if data["options"]["end"] else "")
             + f"; {data['machine']['cpu_count']} CPUs, load average "
               f"{data['machine']['load_average_start']:.1f} -> "
               f"{data['machine']['load_average_end']:.1f}; {data['created']}.", "",
             "| configuration | slots | clips done | elapsed [s] | clips/hour | "
             "motion s per s | scaling efficiency | overhead per task [s] |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, run in data["runs"].items():
        lines.append(f"| {name} | {run['slots']} | {run['done']} | {run['elapsed_s']:.1f} | "
                     f"{run['clips_per_hour']:.0f} | {run['motion_s_per_s']:.2f} | "
                     f"{run['scaling_efficiency']:.2f} | {run['overhead_per_task_s']:.2f} |")
    lines += ["", "Overhead per task: (elapsed x slots - sum of the clips' own wall times) / "
                  "clips, i.e. worker start-up, scheduling and idle slots at the end."]
    if "ray_noop_round_trip_s" in data:
        lines += ["", f"Ray: cluster start {data['ray_cluster_start_s']:.1f} s, empty-task "
                      f"round trip {1000 * data['ray_noop_round_trip_s']:.1f} ms, overhead "
                      f"per task beyond the local pool "
                      f"{data['ray_extra_overhead_per_task_s']:.2f} s."]
    elif "ray_skipped" in data:
        lines += ["", f"Ray not measured: {data['ray_skipped']}."]
    if "cost_model" in data:
        cm = data["cost_model"]
        lines += ["", f"Per clip (1 worker, line fit): {cm['fixed_s_per_clip']:.2f} s fixed "
                      f"(model load, initial-pose settling) + "
                      f"{cm['wall_s_per_motion_s']:.2f} s per second of motion."]
    lines += ["", f"Driver: one manifest rewrite with 2,500 clips takes "
                  f"{1000 * data['manifest_write_s_2500_clips']:.1f} ms.", "",
              f"## Estimate: a {LIBRARY_HOURS:.0f} h library on N nodes of "
              f"{CORES_PER_NODE} cores", "",
              "| nodes | cores | compute [h] | driver bound [h] | estimate [h] |",
              "| ---: | ---: | ---: | ---: | ---: |"]
    for row in data["library_estimate"]:
        lines.append(f"| {row['nodes']} | {row['cores']} | {row['compute_h']:.2f} | "
                     f"{row['driver_h']:.2f} | {row['hours']:.2f} |")
    atomic_write_text(path, "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Command line of the throughput benchmark."""
    from cclik_drake.paths import motions_dir

    parser = argparse.ArgumentParser(prog="python -m cclik_drake.batch.throughput",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="benchmarks", type=Path, metavar="DIR")
    parser.add_argument("--motions", default=None, type=Path, metavar="DIR",
                        help="clip folder (default: the shared motions, $CCLIK_MOTIONS_DIR)")
    parser.add_argument("--end", type=float, default=None, metavar="SECONDS",
                        help="cut every clip at this time [s] (quick runs)")
    parser.add_argument("--clips", default=None, metavar="GLOB",
                        help="only clips whose relative path or name matches")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray configuration")
    args = parser.parse_args(argv)
    motions = args.motions or motions_dir()
    if not motions.is_dir():
        print(f"motions folder not found: {motions}", file=sys.stderr)
        return 2
    data = measure(motions, end=args.end, pattern=args.clips, ray=not args.no_ray)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "batch_throughput.json", json.dumps(data, indent=1) + "\n")
    write_markdown(data, args.out / "BATCH_THROUGHPUT.md")
    print(f"wrote {args.out / 'batch_throughput.json'} and {args.out / 'BATCH_THROUGHPUT.md'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
