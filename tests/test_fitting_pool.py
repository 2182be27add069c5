"""The clutter experiment's default pool: objects the Panda can grasp however they land."""

from __future__ import annotations

import pytest

from vpenv.clutter import ClutterConfig
from vpenv.clutter.rounds import make_pool
from vpenv.objects import load_object_set
from vpenv.sim.pile import FITTING_POOL_MESHES, fitting_pool, middle_extent


def test_fitting_pool_is_25_objects_no_wider_than_the_width_and_none_from_training():
    pool = fitting_pool(0.07)
    assert len(pool) == 25
    assert all(middle_extent(m) <= 0.07 for m in pool)
    categories = [m.category for m in pool]
    assert categories.count("box") == 10 and categories.count("cylinder") == 10
    assert [m.name for m in pool[20:]] == list(FITTING_POOL_MESHES)
    # procedural objects of generator seed 1, not the classifier's training objects (seed 0)
    trained = {tuple(m.mesh.extents.round(6)) for m in load_object_set("boxes,cylinders", split="train", seed=0)}
    assert not any(tuple(m.mesh.extents.round(6)) in trained for m in pool[:20])


def test_fitting_pool_bad_input():
    with pytest.raises(ValueError, match="positive"):
        fitting_pool(0.0)
    with pytest.raises(ValueError, match="only"):
        fitting_pool(0.02)


def test_config_selects_the_pool():
    assert [m.name for m in make_pool(ClutterConfig())] == [m.name for m in fitting_pool(0.07)]
    default_mix = make_pool(ClutterConfig(objects="default"))
    assert max(middle_extent(m) for m in default_mix) > 0.08  # the pile's mix has boxes too wide to grasp
    assert len(make_pool(ClutterConfig(objects="cylinders", pool_size=5, num_objects=3))) == 5
    with pytest.raises(ValueError, match="fit_width"):
        ClutterConfig(fit_width=0.2)
