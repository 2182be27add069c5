"""The default viewpoint maps shipped in ``vpenv/assets/`` (each with a ``.md`` card)."""

from __future__ import annotations

from pathlib import Path

from vpenv.maps.maps import ViewpointMaps

ASSETS = Path(__file__).resolve().parent.parent / "assets"

#: Category -> object-set name used in the asset file names.
_SET_NAMES = {"box": "boxes", "cylinder": "cylinders"}
SAMPLERS = ("curvature", "normal")


def default_map_path(category: str, sampler: str = "curvature", kind: str = "neighbourhood") -> Path:
    """Path of a shipped map for ``category`` (``box``/``cylinder``) and ``sampler``.

    ``kind="neighbourhood"`` (what the smart policy uses): expected counts near a true target;
    ``kind="object"``: the paper's whole-object detection densities (exposure-normalised), for
    Fig. 4.
    """
    if kind not in ("neighbourhood", "object"):
        raise ValueError(f"kind must be 'neighbourhood' or 'object', got {kind!r}")
    if category not in _SET_NAMES:
        raise ValueError(f"shipped maps exist for the categories {tuple(_SET_NAMES)}, not {category!r}")
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    suffix = "" if kind == "neighbourhood" else "_object"
    return ASSETS / f"maps_{_SET_NAMES[category]}_{sampler}{suffix}.npz"


def load_default_maps(sampler: str = "curvature") -> dict[str, ViewpointMaps]:
    """Shipped maps by category for a detector variant.

    Categories without a map of their own use the box map (the paper used the box map for
    every object in clutter), so the result always has ``box``, ``cylinder`` and ``other``.

    Raises:
        FileNotFoundError: if not even the box map of ``sampler`` is shipped.
    """
    box_path = default_map_path("box", sampler)
    if not box_path.is_file():
        raise FileNotFoundError(
            f"no shipped box map for the {sampler!r} sampler at {box_path}; build one with "
            f"`vpenv maps build --object-set boxes --sampler {sampler} --neighbourhood-only "
            f"--normalisation neighbourhood --out {box_path}`"
        )
    maps = {"box": ViewpointMaps.load(box_path)}
    cyl_path = default_map_path("cylinder", sampler)
    maps["cylinder"] = ViewpointMaps.load(cyl_path) if cyl_path.is_file() else maps["box"]
    maps["other"] = maps["box"]
    return maps
