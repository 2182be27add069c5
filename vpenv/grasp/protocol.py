"""What a grasp detector is, for everything that runs one: the :class:`Detector` protocol.

The perception pipeline (:mod:`vpenv.perception`), the env, ``vpenv maps build``, ``vpenv
evaluate`` and ``vpenv experiment offline`` accept any object that has

* ``hand``: the :class:`~vpenv.grasp.hand.HandGeometry` its grasps are made for (mesh labels and
  the target neighbourhood's grasp centre use it), and
* ``detect(cloud, rng, centre=None, radius=None, *, keep=None, neighbourhood=None)`` returning a
  :class:`~vpenv.grasp.grasps.GraspSet` (poses, widths, scores) or a
  :class:`~vpenv.grasp.detector.Detection`.

``centre``/``radius`` bound the workspace ball the detector should search. ``keep`` (a
``GraspSet -> bool mask``) and ``neighbourhood`` (a
:class:`~vpenv.grasp.sampler.TargetNeighbourhood`) are hints a detector may use to skip work on
candidates that will be thrown away; the pipeline applies both to whatever comes back, so a
detector that ignores them gives the same result, only slower. Scores: a candidate is a
positive when its score exceeds the detector's ``threshold`` attribute (0 when it has none).
Labels are the pipeline's job (mesh ground truth), not the detector's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.sampler import TargetNeighbourhood
from vpenv.pointcloud import PointCloud

KeepFilter = Callable[[GraspSet], NDArray[np.bool_]]


@runtime_checkable
class Detector(Protocol):
    """A grasp detector (see the module docstring)."""

    @property
    def hand(self) -> HandGeometry:
        """The hand geometry the candidates are made for (read-only)."""
        ...

    def detect(
        self,
        cloud: PointCloud,
        rng: np.random.Generator,
        centre: NDArray | None = None,
        radius: float | None = None,
        *,
        keep: KeepFilter | None = None,
        neighbourhood: TargetNeighbourhood | None = None,
    ) -> Any:
        """Candidates with poses, widths and scores (a ``GraspSet`` or a ``Detection``)."""
        ...


def detector_threshold(detector: Any) -> float:
    """Score above which ``detector``'s candidates are positives (``threshold`` or 0)."""
    return float(getattr(detector, "threshold", 0.0))


def check_detector(detector: Any) -> Detector:
    """``detector`` if it has ``hand`` and a callable ``detect``; a clear ``TypeError`` otherwise."""
    if not callable(getattr(detector, "detect", None)):
        raise TypeError(f"a detector needs a detect(cloud, rng, ...) method; {type(detector).__name__} has none")
    if not isinstance(getattr(detector, "hand", None), HandGeometry):
        raise TypeError(f"a detector needs a `hand` attribute (a HandGeometry); {type(detector).__name__} has none")
    return detector
