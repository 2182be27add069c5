"""The default viewpoint maps shipped in ``vpenv/assets/`` (each with a ``.md`` card), and which
box map goes with which classifier weights (:func:`default_box_map_for`, :func:`load_box_map`)."""

from __future__ import annotations

import hashlib
import os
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
    maps = {"box": _shipped_box_map(sampler)}
    cyl_path = default_map_path("cylinder", sampler)
    maps["cylinder"] = ViewpointMaps.load(cyl_path) if cyl_path.is_file() else maps["box"]
    maps["other"] = maps["box"]
    return maps


def _shipped_box_map(sampler: str) -> ViewpointMaps:
    """The shipped box map of ``sampler`` (a ``FileNotFoundError`` saying how to build it)."""
    box_path = default_map_path("box", sampler)
    if not box_path.is_file():
        raise FileNotFoundError(
            f"no shipped box map for the {sampler!r} sampler at {box_path}; build one with "
            f"`vpenv maps build --object-set boxes --sampler {sampler} --neighbourhood-only "
            f"--normalisation neighbourhood --out {box_path}`"
        )
    return ViewpointMaps.load(box_path)


# -- pairing weights with their maps -----------------------------------------------------------
def classifier_file(classifier: str | os.PathLike | None, channels: int | None = None) -> Path | None:
    """The weights file a classifier setting (:func:`vpenv.grasp.resolve.resolve_classifier`)
    names: the shipped default's for ``None`` (of ``channels``, default the default variant), a
    shipped name's file, else the path itself; ``None`` for ``"untrained"`` (no file)."""
    from vpenv.grasp.classifier import default_channels, default_weights_path
    from vpenv.grasp.resolve import NAMED_CLASSIFIERS, UNTRAINED, named_classifier_path

    if classifier is None:
        return default_weights_path(default_channels() if channels is None else int(channels))
    if classifier == UNTRAINED:
        return None
    if isinstance(classifier, str) and classifier in NAMED_CLASSIFIERS:
        return Path(named_classifier_path(classifier))
    return Path(classifier)


def classifier_sha256(classifier: str | os.PathLike | None, channels: int | None = None) -> str | None:
    """The sha256 (hex) of the weights file ``classifier`` names (:func:`classifier_file`);
    ``None`` without a file. What a map build records of its weights (``info["classifier_sha256"]``)
    and what :func:`default_box_map_for` pairs weights with their map by."""
    file = classifier_file(classifier, channels)
    if file is None or not file.is_file():
        return None
    return hashlib.sha256(file.read_bytes()).hexdigest()


def weights_hand(classifier: str | os.PathLike | None) -> str:
    """The name of the hand the weights ``classifier`` were trained for: their recorded hand
    (``meta["hand_geometry"]``, named by :data:`vpenv.grasp.hand.HANDS` or by ``meta["hand"]``),
    ``"gpd"`` for weights that record none (the shipped ones, trained on GPD-hand candidates).

    Raises:
        ValueError: the weights do not load, or their hand record is bad.
    """
    from vpenv.grasp.hand import HANDS, HandGeometry, hand_geometry
    from vpenv.grasp.resolve import resolve_classifier

    meta = resolve_classifier(None if classifier is None else str(classifier)).meta or {}
    geometry = meta.get("hand_geometry")
    if geometry is None:
        return "gpd"
    try:
        trained = HandGeometry(**geometry)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"classifier weights {classifier} with a bad hand record ({exc})") from exc
    named = [name for name in HANDS if hand_geometry(name) == trained]
    return named[0] if named else str(meta.get("hand") or "unnamed")


def map_hand(vm: ViewpointMaps) -> str:
    """The hand a map was built with (its build config's ``hand``; builds from before the option
    used GPD's)."""
    return str((vm.info.get("config") or {}).get("hand") or "gpd")


def _map_records_weights(vm: ViewpointMaps, digest: str) -> bool:
    """Whether ``vm`` was built with the weights of sha256 ``digest``: its recorded
    ``classifier_sha256``, else (builds from before that was recorded) the digest of the weights
    file its build config names, when that file is here (as given, or under the repository)."""
    recorded = vm.info.get("classifier_sha256")
    if recorded is not None:
        return bool(recorded == digest)
    path = (vm.info.get("config") or {}).get("classifier")
    if not path:
        return False
    for candidate in (Path(path), ASSETS.parent.parent / path):
        if candidate.is_file():
            return classifier_sha256(str(candidate)) == digest
    return False


def paired_box_map_path(
    classifier: str | os.PathLike, sampler: str = "curvature", maps_dir: str | os.PathLike | None = None
) -> Path | None:
    """The shipped box map (``maps_*.npz`` in ``maps_dir``, default ``vpenv/assets``: category
    ``box``, ``sampler``, the neighbourhood normalisation) built with the weights ``classifier``
    (by their sha256, :func:`_map_records_weights`), the first by file name; ``None`` when none is."""
    digest = classifier_sha256(classifier)
    if digest is None:
        return None
    for path in sorted(Path(ASSETS if maps_dir is None else maps_dir).glob("maps_*.npz")):
        vm = ViewpointMaps.load(path)
        if (
            vm.info.get("category") == "box"
            and vm.info.get("sampler") == sampler
            and vm.params.normalisation == "neighbourhood"
            and _map_records_weights(vm, digest)
        ):
            return path
    return None


def default_box_map_for(
    classifier: str | os.PathLike | None = None, sampler: str = "curvature", maps_dir: str | os.PathLike | None = None
) -> ViewpointMaps:
    """The box map the smart view ranks with for the gpd detector with the weights ``classifier``
    (a weights file, a shipped name, ``"untrained"``; ``None``: the shipped default): the one
    place that pairs a classifier with its map. ``maps_dir``: where the maps recorded for
    weights are looked for (default ``vpenv/assets``).

    * ``None``: the shipped box map (``load_default_maps(sampler)["box"]``);
    * weights a shipped box map was built with (:func:`paired_box_map_path`): that map;
    * other weights trained for the GPD hand (:func:`weights_hand`; the shipped names, weights
      that record no hand): the shipped box map, as for the default;
    * else (weights of another hand, e.g. the Panda's): a one-line ``ValueError`` saying how to
      build their map and pass it (``--box-map``, ``ClutterConfig.box_map``).

    Raises:
        ValueError: as above, or the weights do not load.
        FileNotFoundError: the shipped box map of ``sampler`` is missing.
    """
    if classifier is None:
        return _shipped_box_map(sampler)
    hand = weights_hand(classifier)
    paired = paired_box_map_path(classifier, sampler, maps_dir)
    if paired is not None:
        return ViewpointMaps.load(paired)
    if hand == "gpd":
        return _shipped_box_map(sampler)
    raise ValueError(
        f"no shipped box map was built for the classifier {classifier} (trained for the {hand} hand; the shipped "
        f"box map ranks views for the GPD-hand weights): build one with `vpenv maps build --object-set boxes --sampler {sampler} "
        f"--hand {hand} --classifier {classifier} --neighbourhood-only --normalisation neighbourhood --out "
        "FILE.npz` and pass it with --box-map FILE.npz"
    )


def load_box_map(
    path: str | os.PathLike, classifier: str | os.PathLike | None = None, check_hand: bool = True
) -> ViewpointMaps:
    """The maps file ``path`` as the smart view's box map, for the gpd detector with the weights
    ``classifier`` (``None``: the shipped default). With ``check_hand``, a map built with another
    hand than the weights' (:func:`map_hand`, :func:`weights_hand`) is refused: it ranks views for
    another detector (``check_hand=False``: for detectors without these weights).

    Raises:
        ValueError: one line naming ``path``: no such file, not a readable maps file, or a map of
            another hand; or the weights do not load.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such maps file")
    vm = ViewpointMaps.load(path)
    if not check_hand:
        return vm
    hand, built = weights_hand(classifier), map_hand(vm)
    if hand != built:
        weights = "the shipped classifier" if classifier is None else f"the classifier {classifier}"
        raise ValueError(
            f"{path} is a map built for the {built} hand, but {weights} was trained for the {hand} hand: "
            f"use a map built with `vpenv maps build --hand {hand}` and those weights"
        )
    return vm
