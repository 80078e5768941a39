"""``cclik-drake scenario {run,list,render}``: named YAML scenarios and their diagrams.

* ``scenario run FILE [--name NAME] [--out RUN.npz] [--duration S]`` simulates one
  scenario and prints its summary (opening Meshcat when the scenario asks for it);
* ``scenario list FILE`` prints the scenario names of a file with a one-line synopsis;
* ``scenario render [--check] [--dir DIR]`` regenerates ``DIR/<file-stem>__<name>.dot``
  and ``.svg`` for every scenario of ``DIR/*.yaml`` (default the project's
  ``diagrams/``; see :mod:`cclik_drake.diagram_render`); with ``--check`` nothing is
  written and the exit code is 1 when a rendering is stale, missing or orphaned.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.paths import resolve_data_path
from cclik_drake.scenario import Scenario, load_scenario, load_scenarios

__all__ = ["add_parser", "run", "select_scenario"]


def add_parser(subparsers) -> None:
    """Register the ``scenario`` subcommand and its ``run``, ``list``, ``render`` actions."""
    parser = subparsers.add_parser(
        "scenario", help="run, list or render the named scenarios of a YAML file",
        description="Named retargeting scenarios (several per YAML file, like Drake's "
                    "hardware_sim): run one, list them, or regenerate the Graphviz "
                    "renderings of the shipped diagrams/*.yaml.")
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True

    run_parser = actions.add_parser("run", help="simulate one scenario",
                                    description="Simulate one scenario of FILE, print "
                                                "its summary and optionally write RUN.npz.")
    run_parser.add_argument("file", metavar="FILE", type=Path, help="scenario YAML file")
    run_parser.add_argument("--name", default=None, metavar="NAME",
                            help="scenario name in FILE (needed when FILE holds several)")
    run_parser.add_argument("--out", default=None, metavar="RUN.npz",
                            help="write the run record here")
    run_parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                            help="simulate at most this long [s] (overrides the scenario)")
    run_parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    list_parser = actions.add_parser("list", help="list the scenarios of a file")
    list_parser.add_argument("file", metavar="FILE", type=Path, help="scenario YAML file")

    render_parser = actions.add_parser(
        "render", help="regenerate the Graphviz renderings in diagrams/",
        description="Write DIR/<file-stem>__<name>.dot (normalised Graphviz, compared by "
                    "the tests) and .svg (Graphviz dot -Tsvg; skipped when dot is not "
                    "installed) for every scenario of DIR/*.yaml.")
    render_parser.add_argument("--check", action="store_true",
                               help="write nothing; exit 1 listing stale or missing files")
    render_parser.add_argument("--dir", type=Path, default=None, metavar="DIR",
                               help="scenario folder (default: the project's diagrams/)")
    parser.set_defaults(func=run)


def _is_single_scenario(path: Path) -> bool:
    """Whether the file's root is one scenario rather than a mapping of named ones.

    It is one scenario when a top-level key is a Scenario field or a top-level value is
    not a mapping (named scenarios are mappings), so a misspelt field of a one-scenario
    file is reported as an unknown key rather than as a scenario name.
    """
    import yaml

    try:
        raw = yaml.safe_load(path.read_text())
    except Exception:  # noqa: BLE001 - load_scenarios reports the parse error
        return False
    if not isinstance(raw, dict) or not raw:
        return False
    fields = {f.name for f in dataclasses.fields(Scenario)}
    return bool(set(raw) & fields) or any(
        not isinstance(value, dict | None) for value in raw.values())


def select_scenario(path: str | Path, name: str | None) -> tuple[str, Scenario]:
    """Load scenario ``name`` of ``path`` (or its only one) and return ``(name, scenario)``.

    A file whose top-level keys are all scenario fields is itself one scenario (name
    ``""``); otherwise its top-level keys are scenario names.

    Raises:
        InputFileError: Bad file, or ``name`` is not in it (the message lists the names).
        ConfigError: No ``name`` given for a file holding several scenarios.
    """
    path = resolve_data_path(path)
    if name is None and path.is_file() and _is_single_scenario(path):
        return "", load_scenario(path)
    scenarios = load_scenarios(path)
    if name is None:
        if len(scenarios) == 1:
            return next(iter(scenarios.items()))
        raise ConfigError(f"{path} holds {len(scenarios)} scenarios; choose one with "
                          f"--name: {', '.join(scenarios)}")
    if name not in scenarios:
        raise InputFileError(path, f"no scenario named {name!r}; valid names: "
                                   f"{', '.join(scenarios)}")
    return name, scenarios[name]


def _synopsis(scenario: Scenario) -> str:
    clik = scenario.clik
    parts = [f"motion={scenario.motion}", f"method={clik.method.name}",
             f"tasks={len(clik.resolved_task_names())}"]
    if scenario.servo.enabled:
        parts.append("servo+feedback" if clik.feedback_from_measured else "servo")
    if scenario.obstacles:
        parts.append(f"obstacles={len(scenario.obstacles)}")
    if scenario.visualization.meshcat:
        parts.append("meshcat")
    return " ".join(parts)


def _run(args: argparse.Namespace) -> int:
    from cclik_drake.atomic_io import check_output_path
    from cclik_drake.motion.cleanup import cleanup_notices
    from cclik_drake.run_summary import format_summary, summarize
    from cclik_drake.runner import run_scenario

    if args.out:
        check_output_path(args.out)  # before the run, not after it
    name, scenario = select_scenario(args.file, args.name)
    if args.duration is not None:
        if args.duration <= 0:
            raise ConfigError(f"--duration must be > 0 seconds, got {args.duration}")
        scenario.duration = args.duration
    meshcat = None
    if scenario.visualization.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        # The URL is part of the command's output, so stdout rather than the log.
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    progress = not args.no_progress and sys.stderr.isatty()
    result = run_scenario(scenario, meshcat=meshcat, progress=progress)
    if args.out:
        result.record.save(args.out)
    label = f"{args.file} [{name}]" if name else str(args.file)
    for line in cleanup_notices(result.record.params):
        print(f"Scenario {label}: {line}")
    print(f"Scenario {label}: {format_summary(summarize(result.record))}")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _list(args: argparse.Namespace) -> int:
    args.file = resolve_data_path(args.file)
    if _is_single_scenario(args.file):
        print(f"(the whole file): {_synopsis(load_scenario(args.file))}")
        return 0
    scenarios = load_scenarios(args.file)
    width = max(len(name) for name in scenarios)
    for name, scenario in scenarios.items():
        print(f"{name:<{width}}  {_synopsis(scenario)}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from cclik_drake.diagram_render import (
        DIAGRAMS_DIR,
        check_renderings,
        drake_version,
        render_scenarios,
        rendered_drake_version,
    )

    folder = args.dir if args.dir is not None else DIAGRAMS_DIR
    if args.dir is None and not folder.is_dir():
        raise ConfigError(f"no diagrams/ folder of a source checkout at {folder} (an "
                          "installed package has no renderings); pass --dir DIR")
    if not folder.is_dir():
        raise ConfigError(f"scenario folder {folder} does not exist")
    if args.check:
        report = check_renderings(folder)
        problems = ([f"stale: {n}" for n in report.stale]
                    + [f"missing: {n}" for n in report.missing]
                    + [f"orphaned: {n}" for n in report.orphaned])
        if problems:
            print(f"{len(problems)} rendering(s) in {folder} are not current "
                  "(run `cclik-drake scenario render`):")
            for line in problems:
                print(f"  {line}")
            rendered, running = rendered_drake_version(folder), drake_version()
            if rendered is not None and rendered != running:
                print(f"(they were rendered with drake {rendered}, this is drake {running}, "
                      "whose own systems may have other ports)")
            return 1
        print(f"all renderings in {folder} are current")
        return 0
    report = render_scenarios(folder)
    for name in report.orphaned:
        print(f"removed {folder / name}")
    for name in report.written:
        print(f"wrote {folder / name}")
    if not report.written and not report.orphaned:
        print(f"all renderings in {folder} are current")
    if report.svg_skipped:
        print("Graphviz `dot` not found: the .svg files were skipped (install the Debian "
              "package graphviz)")
    return 0


def run(args: argparse.Namespace) -> int:
    """Execute ``scenario run``, ``scenario list`` or ``scenario render``."""
    return {"run": _run, "list": _list, "render": _render}[args.action](args)
