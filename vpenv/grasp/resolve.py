"""Turning settings into a classifier or a detector: the one place that does it.

* :func:`resolve_classifier`: ``None`` (the shipped weights), ``"untrained"`` (a LeNet with a
  fixed random initialisation, for tests), the name of other shipped weights
  (:data:`NAMED_CLASSIFIERS`: ``"noise-augmented"``, ``"panda"``), a weights file, or a
  :class:`GraspClassifier`; in an inference precision (``float32``, ``bfloat16``, ``int8``).
* :class:`DetectorSettings` and :func:`build_detector`: ``"gpd"`` (the GPD-style CNN detector,
  the default), ``"antipodal"`` (GPD candidates scored by a geometric antipodal quality, no
  CNN), or ``"module:factory"``, a user's callable that takes the :class:`DetectorSettings` and
  returns any object satisfying :class:`vpenv.grasp.protocol.Detector`.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass, field
from typing import Any

from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.protocol import Detector, check_detector

#: ``classifier=UNTRAINED``: a LeNet with a fixed random initialisation (seed 0); its scores are
#: meaningless but deterministic.
UNTRAINED = "untrained"
#: Other shipped weights by name (``classifier="noise-augmented"``): ``name -> file`` in
#: ``vpenv/assets`` (each with its card ``.md`` beside it). ``noise-augmented``: the 3-channel
#: LeNet trained on noise-free and ``sr300`` views (``classifier_noise_augmented.md``).
NAMED_CLASSIFIERS: dict[str, str] = {
    "noise-augmented": "classifier_3ch_noise_augmented.pt",
    # the Panda hand's weights, trained on isolated objects and piles (assets/classifier_panda.md)
    "panda": "classifier_panda_3ch.pt",
}
#: Built-in detectors by name: ``name -> "module:factory"``.
BUILTIN_DETECTORS: dict[str, str] = {
    "gpd": "vpenv.grasp.resolve:gpd_detector",
    "antipodal": "vpenv.grasp.antipodal:antipodal_detector",
}
HAND_AXES = ("curvature", "normal")


def resolve_classifier(
    classifier: Any = None,
    precision: str = "float32",
    device: str = "cpu",
    channels: int | None = None,
    threads: int | None = None,
):
    """A :class:`~vpenv.grasp.classifier.GraspClassifier` from a setting (module docstring);
    ``threads``: the torch threads its inference runs with (``None``: the process's setting;
    a ready classifier object keeps its own)."""
    from vpenv.grasp.classifier import GraspClassifier, LeNet, check_threads, load_default_classifier

    if isinstance(classifier, GraspClassifier):
        return classifier
    threads = check_threads(threads)
    if classifier is None:
        built = load_default_classifier(channels, device=device, precision=precision)
        built.threads = threads
        return built
    if classifier == UNTRAINED:
        import torch

        if precision == "int8":
            raise ValueError("classifier_precision 'int8' needs calibrated weights; the untrained classifier has none")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            net = LeNet(channels=3 if channels is None else int(channels))
        meta = {"weights": "untrained (fixed random init, seed 0)"}
        return GraspClassifier(net, device=device, precision=precision, meta=meta, threads=threads)
    if isinstance(classifier, str) and classifier in NAMED_CLASSIFIERS:
        classifier = named_classifier_path(classifier)
    built = GraspClassifier.load(classifier, channels=channels, device=device, precision=precision)
    built.threads = threads
    return built


def named_classifier_path(name: str):
    """The file of the shipped weights called ``name`` (:data:`NAMED_CLASSIFIERS`)."""
    from importlib import resources
    from pathlib import Path

    if name not in NAMED_CLASSIFIERS:
        raise ValueError(f"no shipped classifier named {name!r}; known: {', '.join(sorted(NAMED_CLASSIFIERS))}")
    return Path(str(resources.files("vpenv") / "assets" / NAMED_CLASSIFIERS[name]))


@dataclass(frozen=True)
class DetectorSettings:
    """What a detector is built from (a ``module:factory`` detector receives this object).

    Attributes:
        name: ``"gpd"``, ``"antipodal"`` or ``"module:factory"``.
        num_samples: candidate-sampler samples per view.
        hand_axis: the hand search's axis, ``"curvature"`` (GPD) or ``"normal"``.
        table_height: a known table top (m) below which no hand may reach, or ``None``.
        classifier, precision, channels, device: the CNN (``gpd`` only; see
            :func:`resolve_classifier`).
        hand: the hand geometry of the candidates.
        torch_threads: torch threads of the CNN's inference (``gpd`` only), set for each call
            and restored after it; ``None`` (default) uses the process's setting. ``1`` for envs
            in worker processes that share the CPUs (``make_vec(..., vectorization_mode="async")``).
    """

    name: str = "gpd"
    num_samples: int = 200
    hand_axis: str = "curvature"
    table_height: float | None = 0.0
    classifier: str | None = None
    precision: str = "float32"
    channels: int | None = None
    device: str = "cpu"
    hand: HandGeometry = field(default_factory=HandGeometry)
    torch_threads: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"detector must be a name or 'module:factory', got {self.name!r}")
        if self.name not in BUILTIN_DETECTORS and ":" not in self.name:
            known = ", ".join(sorted(BUILTIN_DETECTORS))
            raise ValueError(f"unknown detector {self.name!r}: one of {known}, or 'module:factory'")
        if self.hand_axis not in HAND_AXES:
            raise ValueError(f"sampler must be one of {HAND_AXES}, got {self.hand_axis!r}")
        if isinstance(self.num_samples, bool) or int(self.num_samples) != self.num_samples or self.num_samples < 1:
            raise ValueError(f"num_samples must be a positive integer, got {self.num_samples!r}")
        if self.torch_threads is not None and (
            isinstance(self.torch_threads, bool)
            or int(self.torch_threads) != self.torch_threads
            or self.torch_threads < 1
        ):
            raise ValueError(f"torch_threads must be a positive integer or None, got {self.torch_threads!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def sampler(self, num_samples: int | None = None):
        """The GPD candidate sampler these settings describe."""
        from vpenv.grasp.sampler import CandidateSampler, SamplerParams

        n = self.num_samples if num_samples is None else int(num_samples)
        return CandidateSampler(self.hand, SamplerParams(num_samples=n, hand_axis=self.hand_axis))


def gpd_detector(settings: DetectorSettings):
    """The GPD-style detector: hand search, grasp images, LeNet classifier."""
    from vpenv.grasp.detector import GraspDetector

    classifier = resolve_classifier(
        settings.classifier, settings.precision, settings.device, settings.channels, settings.torch_threads
    )
    images = classifier_image_params(classifier, settings.hand)
    return GraspDetector(settings.sampler(), classifier, images, table_height=settings.table_height)


def classifier_image_params(classifier, hand: HandGeometry):
    """The grasp images ``classifier`` was trained on (:class:`~vpenv.grasp.images.ImageParams`),
    after checking that it was trained for ``hand``.

    Weights trained by ``vpenv detector train`` record their hand (``meta["hand"]``, its name;
    ``meta["hand_geometry"]``) and image volume (``meta["image_volume"]``): they image with that
    volume and refuse another hand. Weights that record none (the shipped ones, trained on the
    GPD hand's candidates, see their card) image with GPD's volume whatever the hand.

    Raises:
        ValueError: the weights were trained for another hand, or their hand record is bad.
    """
    from vpenv.grasp.images import ImageParams

    meta = getattr(classifier, "meta", None) or {}
    shape = {"channels": classifier.channels, "size": classifier.image_size}
    geometry = meta.get("hand_geometry")
    if geometry is None:
        return ImageParams(**shape)
    name = meta.get("hand", "recorded")
    try:
        trained = HandGeometry(**geometry)
        volume = ImageParams(**{**dict(meta.get("image_volume") or {}), **shape})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"classifier weights with a bad hand record ({exc})") from exc
    if trained != hand:
        raise ValueError(
            f"classifier weights trained for the {name} hand {trained.to_dict()} cannot score candidates of "
            f"the hand {hand.to_dict()}: build the detector with the weights' hand (DetectorSettings(hand=...)) "
            "or use weights trained for this one"
        )
    return volume


def load_factory(spec: str):
    """The callable named by ``"module:factory"`` (a clear error when it cannot be imported)."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"a detector factory must be given as 'module:factory', got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"detector {spec!r}: cannot import module {module_name!r} ({exc})") from exc
    factory: Any = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise ImportError(f"detector {spec!r}: module {module_name!r} has no {attr!r}")
    if not callable(factory):
        raise TypeError(f"detector {spec!r}: {attr!r} is not callable")
    return factory


def detector_name(detector: Any) -> str:
    """How a detector setting is recorded (results, run keys): a spec string as is, the name of
    :class:`DetectorSettings`, or ``"<module.Class object>"`` for a ready detector object."""
    if isinstance(detector, str):
        return detector
    if isinstance(detector, DetectorSettings):
        return detector.name
    cls = type(detector)
    return f"<{cls.__module__}.{cls.__qualname__} object>"


def check_detector_spec(spec: str | DetectorSettings, build: bool = False) -> DetectorSettings:
    """The settings of ``spec`` if it names a detector that can be made; a one-line error otherwise.

    An unknown name is a ``ValueError``; a ``module:factory`` whose module does not import or has
    no such attribute an ``ImportError``; one that is not callable a ``TypeError``. With
    ``build=True`` a ``module:factory`` is also called once (and its result checked). Call this in
    the process that starts worker processes: a pool worker that cannot build its detector in
    its initializer is restarted forever instead of failing.
    """
    settings = spec if isinstance(spec, DetectorSettings) else DetectorSettings(name=spec)
    load_factory(BUILTIN_DETECTORS.get(settings.name, settings.name))
    if build and settings.name not in BUILTIN_DETECTORS:
        build_detector(settings)
    return settings


def build_detector(settings: DetectorSettings | Detector) -> Detector:
    """The detector ``settings`` name (a ready detector object is checked and returned as is)."""
    if not isinstance(settings, DetectorSettings):
        return check_detector(settings)
    factory = load_factory(BUILTIN_DETECTORS.get(settings.name, settings.name))
    return check_detector(factory(settings))
