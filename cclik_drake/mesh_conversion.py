"""STL collision meshes -> OBJ, so that Drake's proximity role can read a user's URDF.

Drake's collision (proximity) geometry reads ``.obj``, ``.vtk`` and ``.gltf`` meshes, not
``.stl`` (Unitree's G1 ships STL collision meshes). :func:`urdf_for_drake` converts each
STL collision mesh with ``trimesh`` into ``<cache>/meshes/<sha256 of the STL>.obj``
(:func:`cclik_drake.paths.cache_dir`, never next to the user's files; the OBJ is the
mesh's convex hull, which is what Drake's distance queries use) and returns the
URDF *text* with those meshes pointing at the OBJs and every other relative mesh path
made absolute; the caller parses the text (``Parser.AddModelsFromString``). The user's
files are never modified.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from urllib.parse import unquote, urlparse

from cclik_drake.exceptions import ModelError
from cclik_drake.paths import cache_dir

__all__ = ["convert_stl_to_obj", "urdf_for_drake"]


def _resolve_mesh(filename: str, model_path: Path,
                  package_path: Callable[[str], Path | None]) -> Path:
    """The file a URDF mesh ``filename`` refers to (package://, file:// or relative)."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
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
    out = cache_dir() / "meshes" / f"{digest}-hull.obj"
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
        mesh = mesh.convex_hull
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


def urdf_for_drake(model_path: Path,
                   package_path: Callable[[str], Path | None]) -> str | None:
    """URDF text with STL collision meshes replaced by cached OBJs, or None if none.

    Args:
        model_path: The URDF file.
        package_path: Package name -> folder (None: unknown), for ``package://`` URIs.

    Raises:
        ModelError: Invalid XML, or an STL that cannot be read.
    """
    try:
        tree = ET.parse(model_path)
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"cannot load robot model {model_path}: {exc}") from None
    root = tree.getroot()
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
