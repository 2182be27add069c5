"""observation="shape": the point set, the env checkers, replays that serve it, and the PointNet extractor."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from _env_helpers import SMALL, assert_env_checks_clean
from _replay_helpers import make_synthetic_replay

import vpenv  # noqa: F401 - registers the ids
from vpenv.envs.observation import SHAPE_KEYS, encode_shape, make_observation_space
from vpenv.envs.replay import ReplayViewpointEnv
from vpenv.envs.replay_data import ReplayData
from vpenv.geometry import make_pose
from vpenv.training.replay_build import collect_replay_from_env
from vpenv.training.sb3 import REPLAY_ENV_ID, build_model, load_config, settings_from_config
from vpenv.training.shape_features import PointNetViewScoringExtractor

SHAPE = dict(SMALL, observation="shape", shape_points=64)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_encode_shape_frame_crop_subsample_and_padding():
    rot = _rotation_z(np.pi / 2)
    pose, centre = make_pose(rot, [0.0, 0.0, 0.0]), np.array([0.1, 0.2, 0.05])
    # world offsets along the grasp frame's axes, one outside the 0.08 m ball
    points = centre + np.array([[0.04, 0, 0], [0, 0.04, 0], [0, 0, -0.02], [0.0, 0.09, 0.0]]) @ rot.T
    flat, mask = encode_shape(points, pose, centre, 0.08, 8)
    assert flat.shape == (24,) and mask.shape == (8,) and flat.dtype == mask.dtype == np.float32
    assert mask.tolist() == [1, 1, 1, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(flat.reshape(8, 3)[:3], [[0.5, 0, 0], [0, 0.5, 0], [0, 0, -0.25]], atol=1e-7)
    assert not flat.reshape(8, 3)[3:].any()
    # more points than slots: every M / N-th in order, the same every call
    many = centre + np.random.default_rng(0).uniform(-0.04, 0.04, (1000, 3))
    a, ma = encode_shape(many, np.eye(4), centre, 0.08, 16)
    b, _ = encode_shape(many, np.eye(4), centre, 0.08, 16)
    assert ma.all() and a.tobytes() == b.tobytes()
    np.testing.assert_allclose(a.reshape(16, 3), (many[(np.arange(16) * 1000) // 16] - centre) / 0.08, atol=1e-6)
    empty, none = encode_shape(np.zeros((0, 3)), np.eye(4), centre, 0.08, 4)
    assert not empty.any() and not none.any()
    with pytest.raises(ValueError, match="positive"):
        encode_shape(many, np.eye(4), centre, 0.08, 0)


def test_shape_observation_is_an_option_and_the_default_is_unchanged():
    assert set(make_observation_space(10)) == set(make_observation_space(10, shape_points=0))
    assert set(make_observation_space(10, shape_points=32)) - set(make_observation_space(10)) == set(SHAPE_KEYS)
    plain = gym.make("ViewpointGrasp-v0", **SMALL)
    shape = gym.make("ViewpointGrasp-v0", **SHAPE)
    registered = gym.make("ViewpointGraspShape-v0", **SMALL)
    try:
        assert registered.unwrapped.config.observation == "shape"
        assert registered.observation_space["shape_mask"].shape == (256,)
        a, _ = plain.reset(seed=4)
        b, _ = shape.reset(seed=4)
        assert not set(SHAPE_KEYS) & set(a)
        assert shape.observation_space.contains(b)
        for key in a:  # the same episode; only the shape entries are added
            assert np.array_equal(a[key], b[key]), key
        mask = b["shape_mask"]
        assert mask.sum() > 0 and np.all(np.abs(b["shape_points"].reshape(-1, 3)[mask > 0]) <= 1.0)
        assert np.linalg.norm(b["shape_points"].reshape(-1, 3)[mask > 0], axis=1).max() <= 1.0 + 1e-6
        again, _ = shape.reset(seed=4)
        assert all(np.array_equal(b[k], again[k]) for k in b)
        _, reward_plain, *_ = plain.step(int(np.argmax(a["action_mask"])))
        obs_step, reward_shape, *_ = shape.step(int(np.argmax(b["action_mask"])))
        assert reward_plain == reward_shape and np.array_equal(obs_step["shape_points"], b["shape_points"])
        clone = pickle.loads(pickle.dumps(shape.unwrapped))
        try:
            restored = clone._observation()
            assert all(np.array_equal(b[k], restored[k]) for k in b)
        finally:
            clone.close()
    finally:
        for env in (plain, shape, registered):
            env.close()
    with pytest.raises(ValueError, match="observation"):
        gym.make("ViewpointGrasp-v0", **dict(SMALL, observation="pixels"))


def test_depth_and_shape_come_from_the_same_first_view():
    depth_only = gym.make("ViewpointGrasp-v0", **dict(SMALL, include_depth=True))
    both = gym.make("ViewpointGrasp-v0", **dict(SHAPE, include_depth=True))
    first_view = gym.make("ViewpointGrasp-v0", **dict(SHAPE, target="first_view"))
    try:
        a, _ = depth_only.reset(seed=1)
        b, _ = both.reset(seed=1)
        assert np.array_equal(a["depth"], b["depth"])  # adding the shape leaves the depth image as it was
        c, _ = first_view.reset(seed=1)
        assert first_view.observation_space.contains(c) and c["shape_mask"].sum() > 0
    finally:
        for env in (depth_only, both, first_view):
            env.close()


def test_env_checkers_pass_on_the_shape_observation():
    assert_env_checks_clean(**SHAPE)


def test_replay_stores_and_serves_the_shape_observation(tmp_path):
    env = gym.make("ViewpointGrasp-v0", **SHAPE)
    try:
        data, _ = collect_replay_from_env(env, [0, 1])
        live_space = env.observation_space
        first, _ = env.reset(seed=0)
    finally:
        env.close()
    assert data.shape_points == 64
    path = data.save(tmp_path / "shape.npz")
    loaded = ReplayData.load(path)
    replay = ReplayViewpointEnv(data=loaded)
    assert replay.observation_space == live_space
    obs, _ = replay.reset(options={"episode": 0})
    assert all(np.array_equal(obs[k], first[k]) for k in first)
    with pytest.raises(ValueError, match="shape"):
        broken = dict(loaded.observations)
        broken.pop("shape_mask")
        ReplayData(broken, loaded.outcomes, loaded.episode_seeds)


def _batch(data: ReplayData, rows) -> dict[str, th.Tensor]:
    return {k: th.as_tensor(v[rows], dtype=th.float32) for k, v in data.observations.items()}


def test_pointnet_extractor_pools_real_points_only():
    data = make_synthetic_replay(6, 8, np.random.default_rng(0), shape_points=32)
    space = data.observation_space()
    extractor = PointNetViewScoringExtractor(space, use_category=False, point_dims=(16, 32))
    obs = _batch(data, np.arange(6))
    out = extractor(obs)
    assert out.shape == (6, 8 + 64) and th.isfinite(out).all()
    # permuting the real points changes nothing; padding values are never read
    shuffled = {k: v.clone() for k, v in obs.items()}
    pts = shuffled["shape_points"].reshape(6, 32, 3)
    n = int(obs["shape_mask"][0].sum())
    pts[0, :n] = pts[0, :n].flip(0)
    pts[0, n:] = 0.9
    th.testing.assert_close(extractor.shape_encoding(shuffled)[0], extractor.shape_encoding(obs)[0])
    # the shape reaches the context; an empty set gives finite values and gradients
    moved = {k: v.clone() for k, v in obs.items()}
    moved["shape_points"] = moved["shape_points"] * 0.5
    assert not th.allclose(extractor.context(moved), extractor.context(obs))
    empty = {k: v.clone() for k, v in obs.items()}
    empty["shape_mask"].zero_()
    empty["shape_points"].zero_()
    loss = extractor(empty).sum()
    loss.backward()
    assert all(p.grad is None or th.isfinite(p.grad).all() for p in extractor.parameters())
    plain = PointNetViewScoringExtractor(make_synthetic_replay(2, 8, np.random.default_rng(0)).observation_space())
    assert not plain.use_shape


def test_maskable_ppo_trains_a_few_hundred_steps_with_the_extractor_from_the_config(tmp_path):
    from sb3_contrib import MaskablePPO

    path = make_synthetic_replay(64, 8, np.random.default_rng(1), shape_points=32).save(tmp_path / "r.npz")
    settings = settings_from_config(
        load_config("ppo_shapes"),
        env_id=REPLAY_ENV_ID,
        env_kwargs={"path": str(path)},
        n_timesteps=256,
        n_envs=1,
        vec_env="dummy",
        verbose=0,
    )
    settings.hyperparams.update(n_steps=128, batch_size=64, n_epochs=2)
    env = ReplayViewpointEnv(path=path)
    model = build_model(settings, env)
    assert isinstance(model, MaskablePPO)
    extractor = model.policy.features_extractor
    assert isinstance(extractor, PointNetViewScoringExtractor) and extractor.use_shape
    assert not extractor.use_category
    model.learn(256)
    assert model.num_timesteps >= 256
    model.save(tmp_path / "m.zip")
    loaded = MaskablePPO.load(tmp_path / "m.zip", device="cpu")
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, action_masks=env.action_masks(), deterministic=True)
    assert env.action_masks()[int(action)]
    assert isinstance(loaded.policy.features_extractor, PointNetViewScoringExtractor)


@pytest.mark.slow
def test_training_a_few_thousand_steps_on_a_live_shapes_replay(tmp_path):
    """Live episodes of the shapes set with the shape observation, recorded, then 3000 MaskablePPO
    steps with the PointNet extractor; the learned policy acts on live episodes."""
    from vpenv.policies import make_policy
    from vpenv.training.sb3 import train

    kwargs = dict(SHAPE, object_set="shapes?n=40", split="train")
    env = gym.make("ViewpointGrasp-v0", **kwargs)
    try:
        data, _ = collect_replay_from_env(env, range(16))
    finally:
        env.close()
    data.card = {"env_kwargs": kwargs}
    path = data.save(tmp_path / "shapes.npz")
    settings = settings_from_config(
        load_config("ppo_shapes"),
        env_id=REPLAY_ENV_ID,
        env_kwargs={"path": str(path)},
        n_timesteps=3000,
        n_envs=2,
        vec_env="dummy",
        eval_freq=0,
        checkpoint_freq=0,
        log_dir=str(tmp_path / "runs"),
        run_name="shapes",
        save_path=str(tmp_path / "policy.zip"),
        progress_bar=False,
        tensorboard=False,
        verbose=0,
    )
    result = train(settings)
    assert result.train_steps_per_s > 0
    live = gym.make("ViewpointGrasp-v0", **dict(kwargs, split="all"))
    try:
        policy = make_policy(f"learned:{tmp_path / 'policy.zip'}", live)
        obs, _ = live.reset(seed=5)
        action = policy.act(obs)
        assert live.unwrapped.action_masks()[int(action)]
    finally:
        live.close()


def test_a_shape_replay_serves_the_default_observation_on_the_same_episodes():
    data = make_synthetic_replay(6, 8, np.random.default_rng(3), shape_points=32)
    plain = ReplayViewpointEnv(data=data, observation="default")
    shaped = ReplayViewpointEnv(data=data, observation="shape")
    assert set(SHAPE_KEYS) <= set(shaped.observation_space.spaces)
    assert not set(SHAPE_KEYS) & set(plain.observation_space.spaces)
    assert plain.observation_space == make_observation_space(8)
    for index in range(data.num_episodes):
        obs_plain, _ = plain.reset(options={"episode": index})
        obs_shaped, _ = shaped.reset(options={"episode": index})
        assert set(obs_plain) == set(obs_shaped) - set(SHAPE_KEYS)
        for key, value in obs_plain.items():
            np.testing.assert_array_equal(value, obs_shaped[key])
        view = int(np.flatnonzero(plain.action_masks())[0])
        assert plain.step(view)[1] == shaped.step(view)[1]
    with pytest.raises(ValueError, match="needs a replay built with observation=shape"):
        ReplayViewpointEnv(data=make_synthetic_replay(2, 8, np.random.default_rng(0)), observation="shape")
    with pytest.raises(ValueError, match="observation must be one of"):
        ReplayViewpointEnv(data=data, observation="depth")


def test_a_policy_of_the_default_observation_trained_on_a_shape_replay_is_evaluated_without_the_points(tmp_path):
    from vpenv.training.sb3 import eval_env_kwargs

    path = make_synthetic_replay(4, 8, np.random.default_rng(2), shape_points=32)
    path.card["env_kwargs"] = {"object_set": "shapes", "observation": "shape", "split": "train"}
    saved = path.save(tmp_path / "shapes.npz")
    config = load_config("ppo_transfer")
    plain = settings_from_config(
        config, env_id=REPLAY_ENV_ID, env_kwargs={"path": str(saved), "observation": "default"}
    )
    assert eval_env_kwargs(plain)["observation"] == "default" and eval_env_kwargs(plain)["split"] == "test"
    shaped = settings_from_config(config, env_id=REPLAY_ENV_ID, env_kwargs={"path": str(saved)})
    assert eval_env_kwargs(shaped)["observation"] == "shape"  # as the replay was recorded
