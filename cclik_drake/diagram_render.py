"""Deterministic Graphviz renderings of the shipped scenarios' diagrams (``diagrams/``).

Every distinct diagram structure of every ``diagrams/*.yaml`` file gets two files next to
it, named after the first scenario (in file order) with that structure:

* ``<file-stem>__<name>.dot``: the diagram's ``GetGraphvizString(max_depth=1)``,
  normalised (see :func:`normalize_graphviz`) and preceded by a ``//`` header naming the
  scenarios it shows. This is what the currency test compares, so it must be byte-for-byte
  reproducible on any machine with the drake version its header records.
* ``<file-stem>__<name>.svg``: that DOT rendered by Graphviz ``dot -Tsvg``, with a
  comment recording the SHA-256 of the normalised DOT it was made from, so staleness is
  checked without needing Graphviz.

A diagram is built for rendering with a short synthetic reference of the scenario's task
set (:func:`synthetic_reference`), so no motion file (nor the shared mocap folder) is
needed; method and task count do not change the diagram's structure, servo, feedback and
visualisation options do.
"""

from __future__ import annotations

import hashlib
import logging
import re
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.trajectories import PiecewisePolynomial

from cclik_drake.atomic_io import atomic_write_text
from cclik_drake.exceptions import CclikError
from cclik_drake.model import load_robot_model
from cclik_drake.motion.reference import ReferenceTrajectory
from cclik_drake.paths import PROJECT_ROOT
from cclik_drake.scenario import Scenario, load_scenarios, resolve_robot_model

__all__ = [
    "DIAGRAMS_DIR",
    "GRAPHVIZ_MAX_DEPTH",
    "RenderReport",
    "check_renderings",
    "drake_version",
    "expected_renderings",
    "normalize_graphviz",
    "render_scenarios",
    "rendered_drake_version",
    "rendered_scenarios",
    "rendering_stem",
    "scenario_graphviz",
    "shipped_scenario_files",
    "svg_is_current",
    "synthetic_reference",
]

_log = logging.getLogger(__name__)

DIAGRAMS_DIR = PROJECT_ROOT / "diagrams"
"""Folder of the shipped scenario files and their renderings, in a source checkout (an
installed package carries the scenario files only, without renderings)."""

GRAPHVIZ_MAX_DEPTH = 1
"""Depth of the rendering: the top-level systems of the scenario diagram."""

_SYNTHETIC_DURATION = 0.5  # [s] length of the rendering reference
_SVG_HASH_PREFIX = "<!-- cclik-drake dot sha256: "
_RENDER_COMMAND = "cclik-drake scenario render"
_DRAKE_PREFIX = "// Rendered with drake "
# Graphviz ids Drake derives from process-dependent system ids.
_NODE_ID = re.compile(r"\bs(\d+)\b")
_GRAPH_ID = re.compile(r"(?:\bdigraph _|\bcluster)(\d+)")


def shipped_scenario_files(diagrams_dir: str | Path = DIAGRAMS_DIR) -> list[Path]:
    """The scenario files of ``diagrams_dir`` (``*.yaml``), sorted by name."""
    return sorted(Path(diagrams_dir).glob("*.yaml"))


def rendering_stem(scenario_file: str | Path, name: str) -> str:
    """``<file-stem>__<name>``, the file name (without suffix) of one rendering."""
    return f"{Path(scenario_file).stem}__{name}"


def synthetic_reference(scenario: Scenario, *,
                        duration: float = _SYNTHETIC_DURATION) -> ReferenceTrajectory:
    """A still reference at the robot's neutral descriptor positions, in the task order.

    It has the scenario's task set (what ``build_scenario_diagram`` checks) and lasts
    ``duration`` [s] from t = 0, so a diagram can be built without any motion file.
    """
    _, robot = load_robot_model(model_path=resolve_robot_model(scenario),
                                obstacles=scenario.obstacles)
    names = scenario.clik.resolved_task_names()
    context = robot.plant.CreateDefaultContext()
    robot.plant.SetPositions(context, robot.q_neutral)
    x = np.asarray(robot.descriptor_positions(context, names), dtype=float).reshape(-1, 1)
    position = PiecewisePolynomial.FirstOrderHold([0.0, duration], np.hstack([x, x]))
    return ReferenceTrajectory(task_names=names, position=position,
                               velocity=position.derivative(1))


def normalize_graphviz(dot: str) -> str:
    """Make Drake's Graphviz text independent of the process that produced it.

    Drake names nodes ``s<system id>`` and clusters ``cluster<id>...`` (and the graph
    ``_<id>``) after system ids that depend on how many systems the process created
    before, and it writes a diagram's edges in hash-map order. This renumbers every id in
    order of first appearance (systems appear in the order they were added, which is
    deterministic) and sorts each run of consecutive edge lines.
    """
    node_ids: dict[str, str] = {}
    graph_ids: dict[str, str] = {}

    def node(match: re.Match) -> str:
        return "s" + node_ids.setdefault(match.group(1), str(len(node_ids)))

    def graph(match: re.Match) -> str:
        new = graph_ids.setdefault(match.group(1), str(len(graph_ids)))
        return match.group(0)[: -len(match.group(1))] + new

    text = _GRAPH_ID.sub(graph, _NODE_ID.sub(node, dot))
    out: list[str] = []
    edges: list[str] = []
    for line in text.splitlines():
        if "->" in line:
            edges.append(line)
            continue
        out.extend(sorted(edges))
        edges = []
        out.append(line)
    out.extend(sorted(edges))
    return "\n".join(out) + "\n"


def scenario_graphviz(scenario: Scenario, *, meshcat: Meshcat | None = None,
                      max_depth: int = GRAPHVIZ_MAX_DEPTH) -> str:
    """The normalised Graphviz DOT of ``scenario``'s diagram (built on a synthetic reference).

    Args:
        scenario: The scenario.
        meshcat: Needed to include the visualisers of a scenario with
            ``visualization.meshcat``; without it they are left out.
        max_depth: Graphviz depth of nested diagrams.
    """
    from cclik_drake.diagram_builder import build_scenario_diagram

    handles = build_scenario_diagram(scenario=scenario, reference=synthetic_reference(scenario),
                                     meshcat=meshcat)
    return normalize_graphviz(handles.diagram.GetGraphvizString(max_depth=max_depth))


def drake_version() -> str:
    """The installed drake's version (``"unknown"`` when pydrake is not a pip install)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("drake")
    except PackageNotFoundError:
        return "unknown"


def rendered_drake_version(diagrams_dir: str | Path = DIAGRAMS_DIR) -> str | None:
    """The drake version the existing ``.dot`` renderings record (None: none recorded).

    Drake's own systems (the plant, the scene graph) gain ports between releases, so a
    rendering is reproducible only with the drake it was made with.
    """
    for path in sorted(Path(diagrams_dir).glob("*__*.dot")):
        for line in path.read_text().splitlines():
            if not line.startswith("//"):
                break
            if line.startswith(_DRAKE_PREFIX):
                return line[len(_DRAKE_PREFIX):].rstrip(".").strip()
    return None


def _dot_file_text(scenario_file: Path, names: list[str], dot: str) -> str:
    if len(names) == 1:
        what = f"// Diagram of scenario {names[0]!r} of diagrams/{scenario_file.name}.\n"
    else:
        what = (f"// Diagram of the {len(names)} scenarios of diagrams/{scenario_file.name} "
                "with this structure:\n"
                + "".join(f"//   {name}\n" for name in names))
    header = (what + f"// Generated by `{_RENDER_COMMAND}`; do not edit.\n"
              f"{_DRAKE_PREFIX}{drake_version()}.\n")
    return header + dot


def _dot_body(dot_file_text: str) -> str:
    """The DOT without the ``//`` header lines (what the SVG is rendered from)."""
    lines = dot_file_text.splitlines(keepends=True)
    while lines and lines[0].startswith("//"):
        lines.pop(0)
    return "".join(lines)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def expected_renderings(diagrams_dir: str | Path = DIAGRAMS_DIR, *,
                        meshcat_factory: Callable[[], Meshcat] | None = Meshcat
                        ) -> dict[str, str]:
    """File name (``<stem>__<name>.dot``) -> expected content: one rendering per distinct
    diagram structure of each scenario file, named after its first scenario, its header
    listing every scenario of the file with that structure.

    Args:
        diagrams_dir: Folder of the scenario files.
        meshcat_factory: Makes the Meshcat passed to scenarios with visualisation on
            (created once, only if such a scenario exists); None leaves visualisers out.
    """
    meshcat: Meshcat | None = None
    expected: dict[str, str] = {}
    for scenario_file in shipped_scenario_files(diagrams_dir):
        structures: dict[str, list[str]] = {}  # DOT -> the scenarios that have it
        for name, scenario in load_scenarios(scenario_file).items():
            if scenario.visualization.meshcat and meshcat is None and meshcat_factory:
                meshcat = meshcat_factory()
            dot = scenario_graphviz(scenario, meshcat=meshcat)
            structures.setdefault(dot, []).append(name)
        for dot, names in structures.items():
            expected[f"{rendering_stem(scenario_file, names[0])}.dot"] = _dot_file_text(
                scenario_file, names, dot)
    return expected


def rendered_scenarios(dot_file_text: str) -> list[str]:
    """The scenario names a rendering's header says it shows."""
    names: list[str] = []
    for line in dot_file_text.splitlines():
        if not line.startswith("//"):
            break
        match = re.match(r"// Diagram of scenario '(.+)' of ", line)
        if match:
            names.append(match.group(1))
        elif line.startswith("//   "):
            names.append(line[len("//   "):].strip())
    return names


def svg_is_current(svg_path: str | Path, dot_file_text: str) -> bool:
    """Whether ``svg_path`` exists and was rendered from this DOT (its recorded hash)."""
    path = Path(svg_path)
    if not path.is_file():
        return False
    marker = f"{_SVG_HASH_PREFIX}{_sha256(_dot_body(dot_file_text))} -->"
    return marker in path.read_text(errors="replace")


def _render_svg(dot_exe: str, dot_file_text: str, svg_path: Path) -> None:
    body = _dot_body(dot_file_text)
    result = subprocess.run([dot_exe, "-Tsvg"], input=body, capture_output=True, text=True,
                            check=False)
    if result.returncode != 0:
        message = result.stderr.strip().splitlines()
        raise CclikError(f"graphviz failed on {svg_path.name}: "
                         f"{message[0] if message else result.returncode}")
    svg = result.stdout
    marker = f"{_SVG_HASH_PREFIX}{_sha256(body)} -->\n"
    # After the XML declaration and doctype, before the <svg> element.
    at = svg.find("<svg")
    svg = svg[:at] + marker + svg[at:] if at >= 0 else marker + svg
    atomic_write_text(svg_path, svg)


@dataclass
class RenderReport:
    """What :func:`render_scenarios` or :func:`check_renderings` found or did.

    Attributes:
        written: Files (re)written.
        stale: Files whose content is out of date (check mode).
        missing: Expected files that do not exist.
        orphaned: Renderings of scenarios that no longer exist (deleted when rendering).
        svg_skipped: True when Graphviz ``dot`` was not found, so no SVG was written.
    """

    written: list[str] = field(default_factory=list)
    stale: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    orphaned: list[str] = field(default_factory=list)
    svg_skipped: bool = False

    @property
    def current(self) -> bool:
        """True when nothing is stale, missing or orphaned."""
        return not (self.stale or self.missing or self.orphaned)


def _existing_renderings(diagrams_dir: Path) -> set[str]:
    return {p.name for suffix in ("dot", "svg") for p in diagrams_dir.glob(f"*__*.{suffix}")}


def check_renderings(diagrams_dir: str | Path = DIAGRAMS_DIR, *,
                     expected: dict[str, str] | None = None) -> RenderReport:
    """Compare the renderings in ``diagrams_dir`` with freshly generated DOT.

    Args:
        diagrams_dir: Folder of the scenario files and renderings.
        expected: From :func:`expected_renderings` (computed when None).
    """
    folder = Path(diagrams_dir)
    expected = expected_renderings(folder) if expected is None else expected
    report = RenderReport()
    wanted: set[str] = set()
    for dot_name, text in expected.items():
        svg_name = dot_name[: -len(".dot")] + ".svg"
        wanted |= {dot_name, svg_name}
        dot_path = folder / dot_name
        if not dot_path.is_file():
            report.missing.append(dot_name)
        elif dot_path.read_text() != text:
            report.stale.append(dot_name)
        svg_path = folder / svg_name
        if not svg_path.is_file():
            report.missing.append(svg_name)
        elif not svg_is_current(svg_path, text):
            report.stale.append(svg_name)
    report.orphaned = sorted(_existing_renderings(folder) - wanted)
    return report


def render_scenarios(diagrams_dir: str | Path = DIAGRAMS_DIR, *,
                     dot_exe: str | None = None,
                     expected: dict[str, str] | None = None) -> RenderReport:
    """(Re)write the ``.dot`` and ``.svg`` of every shipped scenario that is out of date.

    Up-to-date files are left untouched; renderings of removed scenarios are deleted. The
    SVGs are skipped (``svg_skipped``) when Graphviz ``dot`` is not installed.

    Args:
        diagrams_dir: Folder of the scenario files and renderings.
        dot_exe: The Graphviz ``dot`` executable (default: found on ``PATH``).
        expected: From :func:`expected_renderings` (computed when None).
    """
    folder = Path(diagrams_dir)
    expected = expected_renderings(folder) if expected is None else expected
    dot_exe = dot_exe or shutil.which("dot")
    report = RenderReport(svg_skipped=dot_exe is None)
    for name in check_renderings(folder, expected=expected).orphaned:
        (folder / name).unlink()
        report.orphaned.append(name)
    for dot_name, text in expected.items():
        dot_path = folder / dot_name
        if not dot_path.is_file() or dot_path.read_text() != text:
            atomic_write_text(dot_path, text)
            report.written.append(dot_name)
        svg_path = dot_path.with_suffix(".svg")
        if dot_exe is not None and not svg_is_current(svg_path, text):
            _render_svg(dot_exe, text, svg_path)
            report.written.append(svg_path.name)
    _log.info("rendered %d file(s) into %s", len(report.written), folder)
    return report
