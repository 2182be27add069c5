"""Viewpoint-map data: one record per detected grasp, plus exposure records.

A *detection record* is what the paper stores for every grasp detected from every view
(Sec. IV-B): the viewpoint's (theta, phi) in that grasp's frame, the classifier score and the
ground-truth label, plus the object and view it came from.

An *exposure record* is the (theta, phi) of the camera in the frame of one of a fixed set of
ground-truth grasps of the object, for every view rendered. They say how often each relative
direction was sampled by the data collection, so that map densities can be normalised by it.

Everything is stored in ``.npz`` without pickle (strings as fixed-width unicode arrays and the
metadata as one JSON string).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv.npzio import load_tagged_npz, save_tagged_npz

_FORMAT = "vpenv-map-records-1"


@dataclass
class MapRecords:
    """Detection and exposure records of one category, sampler and set of objects.

    Attributes:
        det_theta, det_phi: ``(N,)`` viewpoint angles in each detected grasp's frame (rad).
        det_score: ``(N,)`` classifier score (logit difference) of each detection.
        det_label: ``(N,)`` bool ground-truth label.
        det_object: ``(N,)`` index into ``object_names``.
        det_view: ``(N,)`` index of the view (within its object) that produced it.
        exp_theta, exp_phi: ``(M,)`` viewpoint angles of ground-truth grasps, one per
            (grasp, view) pair.
        exp_object: ``(M,)`` index into ``object_names``.
        exp_positives, exp_true_positives: ``(M,)`` positives (score > 0) and true positives
            the view detected in that ground-truth grasp's neighbourhood (2 cm / 20 deg), the
            env's quantity (default zeros: not recorded).
        object_names: ``(O,)`` names of the objects.
        object_views: ``(O,)`` number of views rendered per object.
        object_gt_grasps: ``(O,)`` number of ground-truth grasps used for exposure per object.
        meta: free-form JSON-able metadata (category, sampler, command, seed, ...).
    """

    det_theta: NDArray[np.float32]
    det_phi: NDArray[np.float32]
    det_score: NDArray[np.float32]
    det_label: NDArray[np.bool_]
    det_object: NDArray[np.int32]
    det_view: NDArray[np.int32]
    exp_theta: NDArray[np.float32]
    exp_phi: NDArray[np.float32]
    exp_object: NDArray[np.int32]
    object_names: NDArray[np.str_]
    object_views: NDArray[np.int32]
    object_gt_grasps: NDArray[np.int32]
    meta: dict[str, Any] = field(default_factory=dict)
    # ``None`` (not recorded) becomes zeros in __post_init__: an array from then on
    exp_positives: NDArray[np.int32] = None  # type: ignore[assignment]
    exp_true_positives: NDArray[np.int32] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        f32 = lambda a: np.asarray(a, dtype=np.float32).reshape(-1)  # noqa: E731
        i32 = lambda a: np.asarray(a, dtype=np.int32).reshape(-1)  # noqa: E731
        self.det_theta, self.det_phi, self.det_score = f32(self.det_theta), f32(self.det_phi), f32(self.det_score)
        self.det_label = np.asarray(self.det_label, dtype=bool).reshape(-1)
        self.det_object, self.det_view = i32(self.det_object), i32(self.det_view)
        self.exp_theta, self.exp_phi, self.exp_object = f32(self.exp_theta), f32(self.exp_phi), i32(self.exp_object)
        zeros = np.zeros(len(self.exp_theta), np.int32)
        self.exp_positives = zeros.copy() if self.exp_positives is None else i32(self.exp_positives)
        self.exp_true_positives = zeros.copy() if self.exp_true_positives is None else i32(self.exp_true_positives)
        self.object_names = np.asarray(self.object_names, dtype=np.str_).reshape(-1)
        self.object_views, self.object_gt_grasps = i32(self.object_views), i32(self.object_gt_grasps)
        n = len(self.det_theta)
        for name in ("det_phi", "det_score", "det_label", "det_object", "det_view"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"MapRecords.{name} has {len(getattr(self, name))} entries, expected {n}")
        m = len(self.exp_theta)
        for name in ("exp_phi", "exp_object", "exp_positives", "exp_true_positives"):
            if len(getattr(self, name)) != m:
                raise ValueError(f"MapRecords.{name} has {len(getattr(self, name))} entries, expected {m}")
        num_objects = len(self.object_names)
        for name in ("object_views", "object_gt_grasps"):
            if len(getattr(self, name)) != num_objects:
                raise ValueError(f"MapRecords.{name} has {len(getattr(self, name))} entries, expected {num_objects}")
        for name, index in (("det_object", self.det_object), ("exp_object", self.exp_object)):
            if len(index) and (index.min() < 0 or index.max() >= num_objects):
                raise ValueError(f"MapRecords.{name} indexes outside the {num_objects} objects")

    @property
    def num_detections(self) -> int:
        return len(self.det_theta)

    @property
    def num_objects(self) -> int:
        return len(self.object_names)

    @property
    def num_views(self) -> int:
        """Total views rendered over all objects."""
        return int(self.object_views.sum())

    def summary(self) -> dict[str, Any]:
        """Counts for cards and logs (detections counts positives at score > 0)."""
        positives = self.det_score > 0
        return {
            "objects": self.num_objects,
            "views": self.num_views,
            "candidates": self.num_detections,
            "positives": int(positives.sum()),
            "true_positives": int((positives & self.det_label).sum()),
            "exposure_records": int(len(self.exp_theta)),
            "neighbourhood_positives": int(self.exp_positives.sum()),
            "neighbourhood_true_positives": int(self.exp_true_positives.sum()),
        }

    @classmethod
    def empty(cls, meta: dict[str, Any] | None = None) -> MapRecords:
        f, i = np.zeros(0, np.float32), np.zeros(0, np.int32)
        return cls(f, f, f, np.zeros(0, bool), i, i, f, f, i, np.zeros(0, dtype=np.str_), i, i, dict(meta or {}))

    @classmethod
    def concatenate(cls, parts: list[MapRecords], meta: dict[str, Any] | None = None) -> MapRecords:
        """Merge records of disjoint object sets (object indices are renumbered)."""
        if not parts:
            return cls.empty(meta)
        offsets = np.cumsum([0] + [p.num_objects for p in parts])
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return cls(
            det_theta=cat("det_theta"),
            det_phi=cat("det_phi"),
            det_score=cat("det_score"),
            det_label=cat("det_label"),
            det_object=np.concatenate([p.det_object + off for p, off in zip(parts, offsets)]),
            det_view=cat("det_view"),
            exp_theta=cat("exp_theta"),
            exp_phi=cat("exp_phi"),
            exp_object=np.concatenate([p.exp_object + off for p, off in zip(parts, offsets)]),
            object_names=cat("object_names"),
            object_views=cat("object_views"),
            object_gt_grasps=cat("object_gt_grasps"),
            meta=dict(meta if meta is not None else parts[0].meta),
            exp_positives=cat("exp_positives"),
            exp_true_positives=cat("exp_true_positives"),
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``path`` (``.npz``) atomically: a half-written file never has the final name."""
        arrays = {name: getattr(self, name) for name in _ARRAY_FIELDS + _OPTIONAL_FIELDS}
        return save_tagged_npz(path, _FORMAT, arrays, meta={"meta": self.meta})

    @classmethod
    def load(cls, path: str | os.PathLike) -> MapRecords:
        """Read records written by :meth:`save` (no pickle).

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: naming the file, when it is truncated, corrupt, not a map-records file
                or lacks arrays.
        """
        data, meta = load_tagged_npz(path, _FORMAT, "map-records", meta=("meta",), required=_ARRAY_FIELDS)
        arrays: dict[str, Any] = {name: data[name] for name in _ARRAY_FIELDS}
        for name in _OPTIONAL_FIELDS:  # absent in files written before they existed
            arrays[name] = data.get(name)
        return cls(**arrays, meta=meta["meta"])


_ARRAY_FIELDS = (
    "det_theta",
    "det_phi",
    "det_score",
    "det_label",
    "det_object",
    "det_view",
    "exp_theta",
    "exp_phi",
    "exp_object",
    "object_names",
    "object_views",
    "object_gt_grasps",
)
_OPTIONAL_FIELDS = ("exp_positives", "exp_true_positives")
