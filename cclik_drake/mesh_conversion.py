"""STL collision meshes -> OBJ, so that Drake's proximity role can read a user's URDF or
SDFormat model (MJCF models are passed to Drake's parser as they are).

Drake's collision (proximity) geometry reads ``.obj``, ``.vtk`` and ``.gltf`` meshes, not
``.stl`` (Unitree's G1 ships STL collision meshes). :func:`urdf_for_drake` (and
:func:`sdformat_for_drake`) converts each
STL collision mesh with ``trimesh`` into ``<cache>/meshes/<sha256 of the STL>.obj``
(:func:`cclik_drake.paths.cache_dir`, never next to the user's files; the OBJ is the
mesh's convex hull, which is what Drake's distance queries use) and returns the
URDF *text* with those meshes pointing at the OBJs and every other relative mesh path
made absolute; the caller parses the text (``Parser.AddModelsFromString``). The user's
files are never modified.

Hulls of many vertices (G1's have up to 5,583) make every signed-distance query slow, so
the hull is then simplified by :func:`simplified_hull` to an *outer* approximation (it
contains the hull, so no penetration of the hulls is missed) within
:data:`HULL_TOLERANCE_M` of it (docs/robots.md).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np

from cclik_drake.exceptions import ModelError
from cclik_drake.paths import cache_dir

__all__ = ["HULL_TOLERANCE_M", "convert_stl_to_obj", "sdformat_for_drake", "simplified_hull",
           "urdf_for_drake"]

HULL_TOLERANCE_M = 0.001
"""How far the simplified hull of a collision mesh may stick out of the exact hull [m]
(measured as the largest plane offset of its vertices beyond the hull's faces)."""

# Support directions of the first approximation: the axes, face and body diagonals (a
# 26-plane polytope around the hull, refined from there).
_START_DIRECTIONS = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) != (0, 0, 0)]


def _resolve_mesh(filename: str, model_path: Path,
                  package_path: Callable[[str], Path | None]) -> Path:
    """The file a mesh ``filename`` refers to (package://, model://, file:// or relative)."""
    if filename.startswith(("package://", "model://")):
        rest = filename.partition("://")[2]
        package, _, relative = rest.partition("/")
        folder = package_path(package)
        if folder is None:
            raise ModelError(f"{model_path}: mesh {filename!r}: package {package!r} not "
                             "found (no package.xml of that name near the model)")
        return folder / relative
    if filename.startswith("file://"):
        return Path(unquote(urlparse(filename).path))
    path = Path(filename)
    return path if path.is_absolute() else model_path.parent / path


def _first_line(exc: BaseException) -> str:
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)


def simplified_hull(hull, tolerance: float):
    """An outer approximation of a convex ``trimesh.Trimesh`` with few vertices.

    The intersection of some of the hull's supporting half-spaces, chosen greedily: start
    from 26 supporting planes (axes and diagonals), then, while a vertex of the
    intersection lies more than ``tolerance`` beyond a face plane of the hull, cut each
    such vertex by the plane it violates most. The result contains the hull; every vertex of it is
    within ``tolerance`` of every face plane of the hull (for a hull whose dihedral angles
    are not sharp, that is its distance to the hull). A hull whose vertices are already
    few is returned as is.

    Args:
        hull: A convex, watertight mesh (``mesh.convex_hull``).
        tolerance: Largest plane offset of the approximation's vertices [mesh units].
    """
    import trimesh
    from scipy.spatial import HalfspaceIntersection

    normals = np.asarray(hull.face_normals, dtype=float)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles[:, 0], dtype=float))
    vertices = np.asarray(hull.vertices, dtype=float)
    interior = vertices.mean(axis=0)
    directions = np.array(_START_DIRECTIONS, dtype=float)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    planes = np.column_stack([directions, -np.max(vertices @ directions.T, axis=0)])
    while True:
        corners = HalfspaceIntersection(planes, interior).intersections
        approximation = trimesh.convex.convex_hull(corners)
        if len(approximation.vertices) >= len(hull.vertices):
            return hull  # no fewer vertices than the hull itself
        excess = corners @ normals.T - offsets  # (corner, face) offset beyond the face
        outside = np.max(excess, axis=1) > tolerance
        if not np.any(outside):
            return approximation
        # Cut every corner that sticks out by its most violated face plane.
        faces = np.unique(np.argmax(excess[outside], axis=1))
        planes = np.vstack([planes, np.column_stack([normals[faces], -offsets[faces]])])


def convert_stl_to_obj(stl_path: Path, *, model_path: Path | None = None) -> Path:
    """Convert ``stl_path`` to the OBJ of its convex hull in the cache (reused while the
    STL is unchanged).

    The hull, not the full mesh: Drake's signed-distance queries treat every collision
    mesh as its convex hull anyway, so the result is the same, and Drake parses a hull
    of a few hundred faces far faster than G1's meshes of tens of thousands.

    Raises:
        ModelError: The STL is missing, unreadable or not a mesh (naming model and mesh).
    """
    where = f"{model_path}: " if model_path is not None else ""
    try:
        data = stl_path.read_bytes()
    except OSError as exc:
        raise ModelError(f"{where}cannot read mesh {stl_path}: {exc.strerror}") from None
    digest = hashlib.sha256(data).hexdigest()[:32]
    tolerance_um = round(1e6 * HULL_TOLERANCE_M)
    out = cache_dir() / "meshes" / f"{digest}-hull-{tolerance_um}um.obj"
    if out.is_file():
        return out
    import trimesh  # deferred: only models with STL collision meshes need it

    try:
        mesh = trimesh.load_mesh(stl_path, file_type="stl", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types on bad files
        raise ModelError(f"{where}cannot read mesh {stl_path}: {exc}") from None
    if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
        raise ModelError(f"{where}mesh {stl_path} has no triangles")
    try:
        mesh = simplified_hull(mesh.convex_hull, HULL_TOLERANCE_M)
    except Exception as exc:  # noqa: BLE001 - qhull errors on degenerate (flat) meshes
        raise ModelError(f"{where}mesh {stl_path} has no convex hull (flat?): "
                         f"{_first_line(exc)}") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".obj.tmp")
    os.close(fd)
    try:
        mesh.export(tmp, file_type="obj")
        os.replace(tmp, out)  # atomic: concurrent runs never see a partial OBJ
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _parse_model_xml(model_path: Path) -> ET.Element:
    """The root element of a URDF or SDFormat file; ModelError if it cannot be read."""
    try:
        return ET.parse(model_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"cannot load robot model {model_path}: {exc}") from None


def sdformat_for_drake(model_path: Path,
                       package_path: Callable[[str], Path | None]) -> str | None:
    """SDFormat text with STL collision meshes replaced by cached OBJs, or None if none.

    As :func:`urdf_for_drake`: a ``<collision>``'s ``<geometry><mesh><uri>`` naming an
    STL points at its cached OBJ, and every other relative ``<uri>`` (visual meshes,
    ``<include>``) is made absolute, so that the text parses from anywhere.

    Raises:
        ModelError: Invalid XML, or an STL that cannot be read.
    """
    root = _parse_model_xml(model_path)
    collision_uris = {id(uri) for collision in root.iter("collision")
                      for uri in collision.iterfind("geometry/mesh/uri")}
    converted = False
    for uri in root.iter("uri"):
        filename = (uri.text or "").strip()
        if id(uri) in collision_uris and filename.lower().endswith(".stl"):
            resolved = _resolve_mesh(filename, model_path, package_path)
            uri.text = convert_stl_to_obj(resolved, model_path=model_path).as_uri()
            converted = True
        elif filename and "://" not in filename:  # package://, model://: Drake resolves
            uri.text = _resolve_mesh(filename, model_path, package_path).resolve().as_uri()
    if not converted:
        return None
    return ET.tostring(root, encoding="unicode")


def urdf_for_drake(model_path: Path,
                   package_path: Callable[[str], Path | None]) -> str | None:
    """URDF text with STL collision meshes replaced by cached OBJs, or None if none.

    Args:
        model_path: The URDF file.
        package_path: Package name -> folder (None: unknown), for ``package://`` URIs.

    Raises:
        ModelError: Invalid XML, or an STL that cannot be read.
    """
    root = _parse_model_xml(model_path)
    converted = False
    for element in root.iter():
        if element.tag not in ("collision", "visual"):
            continue
        for mesh in element.iter("mesh"):
            filename = mesh.get("filename", "")
            if not filename:
                continue
            resolved = _resolve_mesh(filename, model_path, package_path)
            if element.tag == "collision" and resolved.suffix.lower() == ".stl":
                mesh.set("filename", convert_stl_to_obj(resolved, model_path=model_path).as_uri())
                converted = True
            elif not filename.startswith("package://"):
                mesh.set("filename", resolved.resolve().as_uri())
    if not converted:
        return None
    return ET.tostring(root, encoding="unicode")
