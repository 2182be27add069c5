"""The clutter views as steps (vpenv.clutter.steps), what the robot knows (vpenv.clutter.belief),
and the experiment's rounds as env episodes (vpenv.experiments.clutter_rounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _clutter_helpers import TINY

from vpenv.clutter import ClutterConfig, ClutterSession, ClutterWorld, StrategyParams
from vpenv.clutter.belief import BeliefParams, camera_clear, cloud_centre, sweep_hits
from vpenv.clutter.steps import (
    DEFAULT_STEPS,
    AlignParams,
    AlignStep,
    FirstParams,
    FirstStep,
    HeadOnStep,
    SmartParams,
    SmartStep,
    build_steps,
    parse_strategy,
    strategy_steps,
)
from vpenv.geometry import make_pose
from vpenv.robot import PANDA_HAND


@pytest.fixture(scope="module")
def session():
    return ClutterSession(ClutterConfig(**TINY, max_attempts=2))


# ------------------------------------------------------------------------------ steps and strategies
def test_paper_strategies_are_step_lists():
    assert strategy_steps("1-2-3") == ("first", "smart", "alignment")
    assert strategy_steps("1") == ("first",)
    assert [parse_strategy(s) for s in ("1-2-3", "1-2", "1-3", "1")] == [(1, 2, 3), (1, 2), (1, 3), (1,)]
    assert strategy_steps("first+smart+smart") == strategy_steps("first,smart,smart") == ("first", "smart", "smart")
    assert strategy_steps(["fixed", "head-on"]) == ("fixed", "head-on")
    assert parse_strategy("first+smart+smart") == (1, 2, 2)


@pytest.mark.parametrize("bad", ["smart", "first+first", "first+zoom", "smart+first", "1-2-2", "", "1,2"])
def test_bad_strategies(bad):
    with pytest.raises(ValueError, match="unknown strategy"):
        parse_strategy(bad)


def test_each_step_kind_has_its_own_params_from_the_experiments():
    p = StrategyParams(smart_standoff=0.35, align_distances=(0.3, 0.4), first_view="fixed", ik_checks=7)
    first, smart, align, head_on = build_steps(["first", "smart", "alignment", "head-on"], p)
    assert (
        isinstance(first, FirstStep) and first.params == FirstParams.from_strategy(p) and first.params.mode == "fixed"
    )
    assert isinstance(smart, SmartStep) and smart.params.standoff == 0.35 and smart.params.ik_checks == 7
    assert (
        type(align) is AlignStep
        and align.params == AlignParams.from_strategy(p)
        and align.params.distances == (0.3, 0.4)
    )
    assert isinstance(head_on, HeadOnStep) and head_on.params.fuse and not align.params.fuse
    assert build_steps(["random"], p)[0].params.mode == "random"
    with pytest.raises(ValueError, match="must be positive"):
        SmartParams(standoff=0.0)
    with pytest.raises(ValueError, match="mode"):
        FirstParams(mode="side")


def test_view_2_and_3_have_a_variant_each_and_the_paper_s_by_name():
    """``smart`` ranks with the target's visibility and ``alignment`` registers by default;
    ``smart-map`` and ``alignment-nearest`` are the paper's; the strategy params switch the
    default steps."""
    smart, smart_map, align, nearest = build_steps(
        ["first", "smart", "smart-map", "alignment", "alignment-nearest"], StrategyParams()
    )[1:]
    assert smart.params.visibility and not smart_map.params.visibility and smart_map.name == "smart-map"
    assert align.params.mode == "register" and nearest.params.mode == "nearest"
    assert type(nearest) is AlignStep and nearest.number == align.number == 3
    assert parse_strategy("first+smart-map+alignment-nearest") == (1, 2, 3)
    paper = StrategyParams(align_mode="nearest", smart_visibility=False)
    assert (
        not build_steps("1-2-3", paper)[1].params.visibility and build_steps("1-2-3", paper)[2].params.mode == "nearest"
    )
    with pytest.raises(ValueError, match="align_mode"):
        StrategyParams(align_mode="closest")
    with pytest.raises(ValueError, match="smart_visibility"):
        StrategyParams(smart_visibility=1)
    with pytest.raises(ValueError, match="mode"):
        AlignParams(mode="icp")
    with pytest.raises(ValueError, match="min_fitness"):
        AlignParams(min_fitness=1.5)
    with pytest.raises(ValueError, match="must be positive"):
        SmartParams(visible_min_height=-0.1)


def test_a_registry_is_a_plain_dict_passed_explicitly():
    far = {**DEFAULT_STEPS, "far": lambda p: SmartStep("far", SmartParams.from_strategy(p, standoff=0.45))}
    steps = build_steps("first+far", StrategyParams(), far)
    assert steps[1].name == "far" and steps[1].params.standoff == 0.45
    with pytest.raises(ValueError, match="unknown strategy"):
        build_steps("first+far", StrategyParams())  # not in the default registry
    assert "far" not in DEFAULT_STEPS
    with pytest.raises(TypeError):
        DEFAULT_STEPS["far"] = far["far"]  # the default registry is a constant


# ------------------------------------------------------------------------------ the believed cloud
def _down_grasp(centre) -> np.ndarray:
    """A grasp approaching straight down with its palm face at ``centre`` (grasp frame x = approach)."""
    rotation = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
    return make_pose(rotation, centre)


def test_sweep_counts_what_the_hand_would_hit_and_not_the_object_between_the_fingers():
    params = BeliefParams()
    pose = _down_grasp([0.0, 0.0, 0.10])
    h = PANDA_HAND
    between = [0.0, 0.0, 0.10 - 0.5 * h.hand_depth]  # in the closing region: the object to grasp
    finger_path = [0.0, 0.5 * h.inner_diameter + 0.5 * h.finger_width, 0.10 + 0.05]  # a finger passes here
    finger_end = [0.0, 0.5 * h.inner_diameter + 0.5 * h.finger_width, 0.10 - 0.5 * h.hand_depth]
    body = [0.0, 0.08, 0.10 + 0.12]  # the wide hand body, 0.1 m back plus 2 cm behind the palm face
    outside = [0.0, 0.0, 0.10 - h.hand_depth - 0.01]  # beyond the finger tips
    beside = [0.0, 0.2, 0.10]
    assert sweep_hits(pose, np.array([between, outside, beside]), h, params) == 0
    for point in (finger_path, finger_end, body):
        assert sweep_hits(pose, np.array([point, between]), h, params) == 1, point
    # touching is not colliding: a point just inside a finger's face, within the tolerance
    face = [0.0, 0.5 * h.inner_diameter + 0.5 * params.tolerance, 0.10 - 0.02]
    assert sweep_hits(pose, np.array([face]), h, params) == 0
    assert sweep_hits(pose, np.zeros((0, 3)), h, params) == 0
    assert camera_clear([0.0, 0.0, 0.5], np.array([between]), params)
    assert not camera_clear([0.0, 0.0, 0.085], np.array([between]), params)
    assert cloud_centre(np.zeros((0, 3))) is None
    np.testing.assert_allclose(cloud_centre(np.array([[0.0, 0, 0], [0.2, 0, 0]])), [0.1, 0, 0])


def test_plannable_checks_the_believed_cloud_not_the_meshes(session):
    """A reachable top-down grasp above the table is plannable with an empty cloud; a believed point
    in a finger's path makes it not plannable, whatever the meshes hold (the pile is elsewhere)."""
    world = ClutterWorld(session.pool, session.pile_params, camera=session.runner.near.camera)
    try:
        world.pour(0)
        centre = world.pile_centre() + np.array([0.0, 0.25, 0.0])  # beside the pile: no mesh there
        grasp = _down_grasp(centre + np.array([0.0, 0.0, 0.12]))
        assert world.plannable(grasp, np.zeros((0, 3)))
        y = 0.5 * PANDA_HAND.inner_diameter + 0.5 * PANDA_HAND.finger_width
        obstacle = grasp[:3, 3] + np.array([0.0, y, 0.04])
        assert not world.plannable(grasp, obstacle[None])
        # the same with an object's mesh moved right into the hand: the robot did not see it
        placed = world.objects[0]
        pose = placed.pose.copy()
        pose[:3, 3] = grasp[:3, 3] + np.array([0.0, 0.0, -0.5 * PANDA_HAND.hand_depth])
        world.scene.move_object(placed, pose)
        assert world.plannable(grasp, np.zeros((0, 3)))
    finally:
        world.close()


# ------------------------------------------------------------------------------ the robot knows only what it sees
def _decisions(session, round_index: int, displace: bool) -> list:
    """The decisions of attempt 0 of ``round_index`` with 1-2-3 through the env, up to execution:
    the views' camera poses, every plannability answer, the masks, the target after each step.
    With ``displace`` every object mesh is turned 90 deg about the vertical in place and lifted
    5 mm whenever the camera is not rendering (the meshes then stand where the hand goes): no
    decision may change."""
    from vpenv.experiments.clutter_rounds import EnvPlayer
    from vpenv.policies.clutter import StrategyPolicy

    player = EnvPlayer(session)
    env = player.env("1-2-3")
    world = env.begin_round(round_index)
    true = {o.body_id: o.pose.copy() for o in world.objects}
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    away = {b: make_pose(quarter @ p[:3, :3], p[:3, 3] + np.array([0.0, 0.0, 0.005])) for b, p in true.items()}
    out: list = []

    def place(poses):
        for o in world.objects:
            world.scene.move_object(o, poses[o.body_id])

    look, plannable = world.look, world.plannable

    def looking(joints, rng, centre=None, radius=None):
        place(true)  # the camera renders the true scene
        try:
            view = look(joints, rng, centre, radius)
        finally:
            place(away if displace else true)
        out.append(("view", view.believed.tobytes(), len(view.cloud)))
        return view

    def planning(pose, points, params=None):
        answer = plannable(pose, points, params)
        out.append(("plannable", np.asarray(pose).tobytes(), answer))
        return answer

    world.look, world.plannable = looking, planning
    place(away if displace else true)
    try:
        rng = np.random.default_rng([session.config.seed, round_index, 0])
        obs, info = env.reset(options={"round": round_index, "continue": True, "rng": rng})
        policy = StrategyPolicy(("smart", "alignment"), env.candidate_names)
        while True:
            target = env.target_pose
            out.append(("state", None if target is None else target.tobytes(), env.action_masks().tolist()))
            action = policy.act(obs)
            if action == env.execute_action:
                break
            obs, *_ = env.step(action)
        out.append(("records", [(r.view, r.reachable, r.chosen, r.camera) for r in env._ep["state"].records]))
    finally:
        place(true)
        world.look, world.plannable = look, plannable
    return out


def test_decisions_do_not_read_the_true_scene(session):
    plain = _decisions(session, 3, displace=False)
    moved = _decisions(session, 3, displace=True)
    assert [d[0] for d in plain].count("view") >= 2 and any(d[0] == "plannable" for d in plain)
    assert moved == plain


# ------------------------------------------------------------------------------ the rounds are env episodes
def test_a_round_is_the_envs_episodes(session):
    """Attempt 0 of a round (run_round) is the env's episode with the strategy's policy, and the env
    keeps the round's pile between the episodes of the round."""
    from vpenv.experiments.clutter_rounds import EnvPlayer, run_round
    from vpenv.policies.clutter import StrategyPolicy

    record = run_round(session, "1-3", 1)
    first = record["attempts"][0]
    env = EnvPlayer(session).env("1-3")
    world = env.begin_round(1)
    try:
        before = len(world.objects)
        obs, info = env.reset(options={"round": 1, "continue": True, "attempt": 0})
        policy = StrategyPolicy(("alignment",), env.candidate_names)
        terminated = False
        while not terminated:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        assert info["success"] == first["success"] and info["failure"] == first["failure"]
        assert info["no_grasp"] == first["no_grasp"]
        if not info["no_grasp"]:
            assert info["attempt"]["object"] == first["object"]
            assert info["attempt"]["position_error"] == pytest.approx(first["position_error"], abs=0.0)
        assert env.world is world and len(world.objects) == before - int(info["success"]) - len(
            (info["attempt"] or {}).get("lost", [])
        )
        obs, info = env.reset(options={"round": 1, "continue": True, "attempt": 1})  # the same pile, no pour
        assert env.world is world and info["pours"] == 0 and info["objects"] == len(world.objects)
    finally:
        env.close()
    assert math.isfinite(record["seconds"])


def test_env_candidates_are_registered_steps(session):
    from vpenv.envs.clutter_env import ViewpointGraspClutterEnv

    def make(**kwargs):
        return ViewpointGraspClutterEnv(clutter=session.config, session=session, **kwargs)

    env = make(num_views=0, steps=("head-on", "smart"), first="fixed")
    assert env.candidate_names == ["head-on", "smart"] and env.alignment_index is None
    assert env.first_step.params.mode == "fixed" and env.action_space.n == 3
    far = {**DEFAULT_STEPS, "far": lambda p: SmartStep("far", SmartParams.from_strategy(p, standoff=0.45))}
    assert (
        ViewpointGraspClutterEnv(clutter=session.config, session=session, registry=far, steps=("far",)).candidate_names[
            -1
        ]
        == "far"
    )
    for kwargs, message in (
        (dict(steps=("zoom",)), "unknown step 'zoom'"),
        (dict(steps=("first",)), "first-view step"),
        (dict(first="smart"), "not a first-view step"),
        (dict(num_views=-1), "num_views"),
    ):
        with pytest.raises(ValueError, match=message):
            make(**kwargs)
    with pytest.raises(ValueError, match="session"):
        ViewpointGraspClutterEnv(session=session, num_objects=3)
