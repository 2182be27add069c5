"""Object-set specs: ``boxes``, ``cylinders``, ``pybullet``, ``dir:PATH``, joined by commas.

Each part may carry options after ``?`` as ``key=value`` pairs joined by ``&``:

* ``boxes?n=80``, ``cylinders?n=80``: number of generated objects (default 60);
* ``shapes?n=500&family=union``: the first ``n`` procedural shapes (default 2000), optionally
  only one family (``superquadric``, ``union``, ``hull``; :mod:`vpenv.objects.shapes`);
* ``dir:PATH?scale=0.001&category=box``: unit scale of the files and their category.
"""

from __future__ import annotations

from urllib.parse import parse_qsl

from vpenv.objects.directory import make_directory_set
from vpenv.objects.model import SPLITS, ObjectModel
from vpenv.objects.procedural import DEFAULT_COUNT, make_boxes, make_cylinders
from vpenv.objects.pybullet_set import make_pybullet_set
from vpenv.objects.shapes import DEFAULT_SHAPES, make_shapes

#: What a ``split`` argument (and the commands' ``--split``) may be: ``"all"`` means every object.
SPLIT_CHOICES: tuple[str, ...] = (*SPLITS, "all")

BUILTIN_SETS: dict[str, str] = {
    "boxes": "procedural boxes (household sizes, thin side 3-8 cm)",
    "cylinders": "procedural cylinders (diameter 3-8 cm, height 6-20 cm)",
    "pybullet": "pybullet_data meshes: random_urdfs (test = folders ending in 0) + duck, mug, teddy",
    "shapes": "procedural superquadrics, unions of 2-4 primitives and convex hulls (thin side 3-8 cm; test = seed hash % 5 == 0)",
}


def _parse_part(part: str) -> tuple[str, str, dict[str, str]]:
    """``'dir:/x?scale=0.001'`` -> ``('dir', '/x', {'scale': '0.001'})``."""
    body, _, query = part.partition("?")
    options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)))
    kind, _, arg = body.partition(":") if body.startswith("dir:") else (body, "", "")
    return kind.strip(), arg, options


def _number(options: dict[str, str], key: str, cast, default, part: str):
    if key not in options:
        return default
    try:
        return cast(options.pop(key))
    except ValueError as exc:
        raise ValueError(f"object set {part!r}: option {key} must be a {cast.__name__}") from exc


def _load_part(part: str, seed: int) -> list[ObjectModel]:
    try:
        kind, arg, options = _parse_part(part)
    except ValueError as exc:
        raise ValueError(f"object set {part!r}: bad options ({exc})") from exc
    models: list[ObjectModel]
    if kind in ("boxes", "cylinders"):
        count = _number(options, "n", int, DEFAULT_COUNT, part)
        models = (make_boxes if kind == "boxes" else make_cylinders)(count=count, seed=seed)
    elif kind == "shapes":
        count = _number(options, "n", int, DEFAULT_SHAPES, part)
        models = [*make_shapes(count=count, seed=seed, family=options.pop("family", None))]
    elif kind == "pybullet":
        models = make_pybullet_set()
    elif kind == "dir":
        if not arg:
            raise ValueError(f"object set {part!r}: dir: needs a folder, e.g. dir:/data/ycb?scale=0.001")
        scale = _number(options, "scale", float, 1.0, part)
        category = options.pop("category", "other")
        models = make_directory_set(arg, scale=scale, category=category)
    else:
        raise ValueError(f"unknown object set {kind!r} in {part!r}; use {', '.join(BUILTIN_SETS)} or dir:PATH")
    if options:
        raise ValueError(f"object set {part!r}: unknown option(s) {sorted(options)}")
    return models


def load_object_set(spec: str, split: str | None = "train", seed: int = 0) -> list[ObjectModel]:
    """Models of one or more object sets.

    Args:
        spec: ``boxes``, ``cylinders``, ``shapes``, ``pybullet``, ``dir:PATH[?scale=S&category=C]`` or several
            joined by commas (module docstring).
        split: ``"train"``, ``"test"``, or ``"all"`` (or ``None``) for all objects.
        seed: generator seed of the procedural sets (0 gives the canonical sets).

    Raises:
        ValueError: unknown set or split, bad options, unreadable/empty mesh files, empty folders.
    """
    if split is not None and split not in SPLIT_CHOICES:
        raise ValueError(f"split must be one of {SPLIT_CHOICES} or None, got {split!r}")
    if split == "all":
        split = None
    parts = [p.strip() for p in str(spec).split(",") if p.strip()]
    if not parts:
        raise ValueError("empty object-set spec")
    models: list[ObjectModel] = []
    for part in parts:
        models.extend(_load_part(part, seed))
    if split is not None:
        models = [m for m in models if m.split == split]
    return models


def no_objects_message(spec: str, split: str | None) -> str:
    """The error message for an object set with no objects in ``split``.

    A ``dir:`` folder's meshes are split by their sorted index (every 5th is test), so a folder
    of four meshes has no test object: for ``dir:`` sets the message suggests ``--split all``.
    """
    split_name = "all" if split is None else split
    message = f"object set {spec!r} has no {split_name} objects"
    if split_name != "all" and any(p.strip().startswith("dir:") for p in str(spec).split(",")):
        message += (
            "; a dir: folder's meshes are split by sorted index (every 5th is test, the rest train), "
            "so use --split all (split='all') to use every mesh of the folder"
        )
    return message


def require_object_set(spec: str, split: str | None = "train", seed: int = 0) -> list[ObjectModel]:
    """:func:`load_object_set`, raising when the set has no objects in ``split``.

    Raises:
        ValueError: as :func:`load_object_set`, and :func:`no_objects_message` for an empty split.
    """
    models = load_object_set(spec, split=split, seed=seed)
    if not models:
        raise ValueError(no_objects_message(spec, split))
    return models


def object_set_summary(seed: int = 0) -> dict[str, dict]:
    """For each built-in set: description, category counts and train/test counts."""
    summary: dict[str, dict] = {}
    for name, description in BUILTIN_SETS.items():
        models = load_object_set(name, split=None, seed=seed)
        categories: dict[str, int] = {}
        for model in models:
            categories[model.category] = categories.get(model.category, 0) + 1
        summary[name] = {
            "description": description,
            "total": len(models),
            "train": sum(m.split == "train" for m in models),
            "test": sum(m.split == "test" for m in models),
            "categories": categories,
        }
    return summary
