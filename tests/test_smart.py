"""Smart and accuracy-map policies pick the argmax feasible view of their map."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from vpenv import geometry
from vpenv.envs.observation import build_observation
from vpenv.maps.maps import MAP_NAMES, ViewpointMaps, angle_grid
from vpenv.policies.smart import AccuracyMapPolicy, SmartPolicy


def _peaked_maps(theta0: float, phi0: float, acc_theta: float = 0.0, acc_phi: float = 0.0) -> ViewpointMaps:
    """Hand-made maps (for testing the policy only): TP - FP peaks at (theta0, phi0) and the
    accuracy map at (acc_theta, acc_phi)."""
    theta, phi = angle_grid(0.05)
    tt, pp = np.meshgrid(theta, phi)
    dirs = geometry.angles_to_direction(tt, pp)
    bump = lambda t, p: np.exp(-4 * np.arccos(np.clip(dirs @ geometry.angles_to_direction(t, p), -1, 1)) ** 2)
    tp = bump(theta0, phi0)
    fp = 0.1 * np.ones_like(tp)
    maps = {"all": tp + fp, "tp": tp, "fp": fp, "accuracy": bump(acc_theta, acc_phi), "tp_minus_fp": tp - fp}
    return ViewpointMaps(theta, phi, maps, np.ones_like(tp))


def _obs(rng, k=16, category="box", mask=None):
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot[:, 2] *= np.sign(np.linalg.det(rot))  # a proper rotation
    target = geometry.make_pose(rot, [0.0, 0.0, 0.1])
    dirs_world = geometry.fibonacci_hemisphere(k)
    local = dirs_world @ target[:3, :3]
    mask = np.ones(k, bool) if mask is None else mask
    return build_observation(target, target[:3, 3], category, local, mask), local


def test_smart_picks_argmax_feasible_view():
    rng = np.random.default_rng(0)
    vm = _peaked_maps(1.0, 0.3)
    policy = SmartPolicy(spaces.Discrete(16), maps={"box": vm})
    for _ in range(10):
        obs, local = _obs(rng)
        theta, phi = geometry.direction_to_angles(local)
        expected = int(np.argmax(vm.query(theta, phi)))
        assert policy.act(obs) == expected
        # mask the best view out: the policy must take the best remaining one
        mask = np.ones(16, bool)
        mask[expected] = False
        obs2 = {**obs, "action_mask": mask.astype(np.float32)}
        values = vm.query(theta, phi)
        values[expected] = -np.inf
        assert policy.act(obs2) == int(np.argmax(values))


def test_smart_chooses_view_nearest_peak_and_category_maps():
    rng = np.random.default_rng(1)
    box = _peaked_maps(1.0, 0.3)
    cyl = _peaked_maps(-2.0, -0.2)
    policy = SmartPolicy(spaces.Discrete(64), maps={"box": box, "cylinder": cyl})
    for category, peak in (("box", (1.0, 0.3)), ("cylinder", (-2.0, -0.2)), ("other", (1.0, 0.3))):
        obs, local = _obs(rng, k=64, category=category)
        chosen = policy.act(obs)
        target_dir = geometry.angles_to_direction(*peak)
        assert chosen == int(np.argmax(local @ target_dir)), category  # nearest view to the peak


def test_accuracy_map_policy_uses_accuracy_map():
    rng = np.random.default_rng(2)
    vm = _peaked_maps(1.0, 0.3, acc_theta=-1.5, acc_phi=0.5)
    obs, local = _obs(rng, k=64)
    acc = AccuracyMapPolicy(spaces.Discrete(64), maps={"box": vm})
    smart = SmartPolicy(spaces.Discrete(64), maps={"box": vm})
    assert acc.act(obs) == int(np.argmax(local @ geometry.angles_to_direction(-1.5, 0.5)))
    assert acc.act(obs) != smart.act(obs)


def test_continuous_action_returns_chosen_view_angles():
    rng = np.random.default_rng(3)
    vm = _peaked_maps(1.0, 0.3)
    obs, local = _obs(rng, k=32)
    index = SmartPolicy(spaces.Discrete(32), maps={"box": vm}).act(obs)
    action = SmartPolicy(spaces.Box(-1, 1, (2,), np.float32), maps={"box": vm}).act(obs)
    theta, phi = geometry.direction_to_angles(local[index])
    np.testing.assert_allclose(action, [theta / np.pi, phi / (np.pi / 2)], atol=1e-6)


def test_bad_arguments():
    vm = _peaked_maps(0.0, 0.0)
    with pytest.raises(ValueError, match="unknown map"):
        SmartPolicy(spaces.Discrete(4), maps={"box": vm}, map_name="best")
    with pytest.raises(ValueError, match="'box' map"):
        SmartPolicy(spaces.Discrete(4), maps={"cylinder": vm})
    with pytest.raises(TypeError, match="ViewpointMaps"):
        SmartPolicy(spaces.Discrete(4), maps={"box": "maps.npz"})
    policy = SmartPolicy(spaces.Discrete(8), maps={"box": vm})
    obs, _ = _obs(np.random.default_rng(0), k=8, mask=np.zeros(8, bool))
    with pytest.raises(ValueError, match="no feasible view"):
        policy.choose_view(obs)
    assert policy.act(obs) == 0  # act answers view 0 (the env ends such an episode with reward 0)
    assert set(MAP_NAMES) == set(vm.maps)


def test_make_policy_builds_smart_from_map_files(tmp_path):
    from types import SimpleNamespace

    from vpenv.policies import make_policy

    box, cyl = _peaked_maps(1.0, 0.3), _peaked_maps(-2.0, -0.2)
    box.info["category"], cyl.info["category"] = "box", "cylinder"
    paths = [box.save(tmp_path / "b.npz"), cyl.save(tmp_path / "c.npz")]
    env = SimpleNamespace(action_space=spaces.Discrete(64), kwargs={"sampler": "curvature"})
    env.unwrapped = env
    smart = make_policy(f"smart:{paths[0]},{paths[1]}", env)
    acc = make_policy(f"accuracy-map:{paths[0]}", env)
    assert isinstance(smart, SmartPolicy) and type(acc) is AccuracyMapPolicy
    assert acc.map_name == "accuracy" and smart.map_name == "tp_minus_fp"
    obs, local = _obs(np.random.default_rng(4), k=64, category="cylinder")
    assert smart.act(obs) == int(np.argmax(local @ geometry.angles_to_direction(-2.0, -0.2)))
    with pytest.raises(ValueError, match="two map files"):
        make_policy(f"smart:{paths[0]},{paths[0]}", env)


def test_smart_spec_can_choose_another_map(tmp_path):
    from types import SimpleNamespace

    from vpenv.policies import make_policy

    vm = _peaked_maps(1.0, 0.3, acc_theta=-1.5, acc_phi=0.5)
    vm.info["category"] = "box"
    path = vm.save(tmp_path / "b.npz")
    env = SimpleNamespace(action_space=spaces.Discrete(64), kwargs={})
    env.unwrapped = env
    assert make_policy(f"smart:{path},map=accuracy", env).map_name == "accuracy"
    assert make_policy(f"smart:map=tp,{path}", env).map_name == "tp"
    with pytest.raises(ValueError, match="unknown smart-policy options"):
        make_policy(f"smart:{path},bandwidth=2", env)
    with pytest.raises(ValueError, match="fixed map"):
        make_policy(f"accuracy-map:{path},map=tp", env)


def test_shipped_maps_and_default_smart_policy():
    from vpenv.maps.defaults import default_map_path, load_default_maps

    assert default_map_path("box", "curvature").name == "maps_boxes_curvature.npz"
    assert default_map_path("cylinder", "normal", "object").name == "maps_cylinders_normal_object.npz"
    with pytest.raises(ValueError, match="kind"):
        default_map_path("box", "curvature", "paper")
    with pytest.raises(ValueError, match="categories"):
        default_map_path("other")
    maps = load_default_maps("curvature")
    assert set(maps) == {"box", "cylinder", "other"} and maps["other"] is maps["box"]
    assert maps["box"].params.normalisation == "neighbourhood" and maps["box"].info["category"] == "box"
    assert maps["box"].best_view()[2] > 0  # TP - FP is positive somewhere near true targets
    policy = SmartPolicy(spaces.Discrete(32))  # the shipped maps
    obs, _ = _obs(np.random.default_rng(5), k=32)
    assert 0 <= policy.act(obs) < 32
