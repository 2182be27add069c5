"""Ground-truth target grasps: a random true grasp of an object near a random surface point.

This is the paper's offline protocol for choosing the grasp the robot wants; the env uses it
for ``target="ground_truth"`` and ``vpenv detector generate --candidates target`` uses it to
draw training examples from the same neighbourhoods the env's reward counts.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.grasp.sampler import CandidateSampler


def sample_true_target(
    truth: MeshGroundTruth,
    sampler: CandidateSampler,
    rng: np.random.Generator,
    roi_radius: float,
    min_height: float,
    tries: int = 3,
    chunk: int = 32,
    max_labelled: int = 128,
) -> NDArray[np.float64] | None:
    """Pose ``(4, 4)`` of a random true grasp, or ``None`` when ``tries`` points give none.

    Candidates are sampled on the mesh's surface cloud in the ``roi_radius`` ball around a
    random surface point higher than ``min_height`` (grasp centres lower than half the hand's
    height would put a finger into the table), then labelled in random chunks of ``chunk``
    until one holds a true grasp (at most ``max_labelled`` per point); the target is a random
    true grasp of that chunk.
    """
    surface = truth.surface_cloud()
    above = np.flatnonzero(surface.points[:, 2] > min_height)
    if above.size == 0:
        return None
    for _ in range(tries):
        centre = surface.points[int(above[int(rng.integers(above.size))])]
        candidates = sampler.sample(surface, rng, centre=centre, radius=roi_radius)
        order = rng.permutation(len(candidates))[:max_labelled]
        for start in range(0, len(order), chunk):
            index = order[start : start + chunk]
            labels = np.asarray(truth.label(candidates.subset(index)), dtype=bool)
            if labels.any():
                return candidates.poses[int(rng.choice(index[labels]))]
    return None
