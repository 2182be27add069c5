"""``dir:PATH`` object sets: every mesh file (OBJ/STL/PLY/GLB/GLTF/OFF) found under a folder.

Files are found recursively and sorted by relative path; each becomes one object named by that
path (without extension). Units are metres unless ``scale`` says otherwise (0.001 for mm files).
The split follows the procedural sets' rule on the sorted index (every 5th object is test).
Meshes are read eagerly so that a bad file is reported when the set is loaded.
"""

from __future__ import annotations

from pathlib import Path

from vpenv.objects.model import CATEGORIES, MESH_EXTENSIONS, ObjectModel, read_mesh
from vpenv.objects.procedural import split_of


def find_mesh_files(folder: Path) -> list[Path]:
    """Mesh files under ``folder`` (recursive), sorted."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_EXTENSIONS)


def make_directory_set(path: str | Path, scale: float = 1.0, category: str = "other") -> list[ObjectModel]:
    """Models for the mesh files under ``path``.

    Raises:
        ValueError: if the folder does not exist, holds no mesh files, or a file is unreadable
            or empty (the message names the file); if ``category`` is unknown.
    """
    folder = Path(path).expanduser()
    if category not in CATEGORIES:
        raise ValueError(f"category must be one of {CATEGORIES}, got {category!r}")
    if not folder.is_dir():
        raise ValueError(f"object folder {folder} does not exist or is not a folder")
    files = find_mesh_files(folder)
    if not files:
        raise ValueError(f"object folder {folder} has no mesh files ({', '.join(MESH_EXTENSIONS)})")
    models = []
    for index, file in enumerate(files):
        mesh = read_mesh(file, scale=scale)
        models.append(
            ObjectModel(
                name=file.relative_to(folder).with_suffix("").as_posix(),
                category=category,
                mesh=mesh,
                split=split_of(index),
                source=str(file),
                params={"scale": scale},
            )
        )
    return models
