"""The honest singulation task in real PyBullet: lost objects fail, pushes start on free
table and move what lies in their way, the oracle's lookahead leaves no trace, and VPG's
no-change rule in the learner's target."""

import numpy as np
import pytest
import torch

from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.env import SagEnv
from actors.sim.objects import ObjectSpec
from actors.sim.oracle import OraclePolicy, outcome_score
from actors.sim.policies import HeuristicPolicy, RandomPolicy
from actors.sim.pushes import free_patch, push_candidates
from actors.sim.rewards import LOST_OBJECT_REWARD, push_reward, vpg_push_reward
from actors.sim.testcases import TestCase
from learner.loss import td_targets
from learner.trainer import make_batch
from lab.evaluation.singulation import aggregate, honest_firsts
from sag.types import Action, ClutterFeatures, Stage

RES = 0.002
CUBE = 0.03
(X0, X1), (Y0, Y1), _ = WORKSPACE


def cubes(xy, size=CUBE):
    return TestCase(
        "hand",
        objects=[
            ObjectSpec("cube", (size,) * 3, (0.2, 0.6, 0.3), (x, y, size / 2 + 1e-4), (0, 0, 0, 1)) for x, y in xy
        ],
    )


def pixel(x, y):
    return int(round((y - Y0) / RES - 0.5)), int(round((x - X0) / RES - 0.5))


def xy_of(env):
    return env.observation.object_poses[:, :2].copy()


@pytest.fixture(scope="module")
def env():
    e = SagEnv(EnvConfig(segmenter="ground-truth", num_objects=6, layout="packed"), seed=0)
    yield e
    e.close()


def test_push_off_the_edge_loses_the_object_and_fails_the_trial(env):
    # a cube 3 cm inside the +x edge, pushed along +x from free table behind it
    edge_x = X1 - 0.03
    env.reset(Stage.SINGULATION, cubes([(edge_x, 0.0), (-0.6, 0.1), (-0.6, -0.1)]))
    assert env.singulation_success(0.06)  # three cubes far apart: singulated at the start
    r, c = pixel(edge_x - 0.045, 0.0)
    res = env.step(Action("push", r, c, 0))
    assert res.info["out_of_workspace_ids"]
    assert res.reward == LOST_OBJECT_REWARD and res.info["reward_case"] == "object-lost"
    assert res.done and res.info["done_reason"] == "object-lost"
    assert res.info["objects_present"] == 2 and res.info["objects_lost"] == 1
    # the two cubes left are far apart, yet nothing is singulated with one lost
    assert not any(env.singulation_success(p) for p in (0.01, 0.06, 0.10))
    assert not res.info["singulated"]


def test_lost_trial_fails_at_every_p_in_the_evaluation():
    reached = {"6": 2, "7": 3, "8": None, "9": None, "10": None}
    assert honest_firsts(reached, lost=0) == reached
    assert honest_firsts(reached, lost=1) == {k: None for k in reached}
    trials = [
        {
            "first_success": honest_firsts(reached, 1),
            "objects_lost": 1,
            "changed_per_push": [True, False],
            "rewards_per_push": [1.0, -1.0],
            "reward_cases_per_push": ["cov-up", "object-lost"],
        },
        {
            "first_success": honest_firsts(reached, 0),
            "objects_lost": 0,
            "changed_per_push": [True, True, True],
            "rewards_per_push": [1.0, 0.5, 0.0],
            "reward_cases_per_push": ["density-down", "dist-up", "none"],
        },
    ]
    s = aggregate(trials)
    assert s["reward_per_push"] == pytest.approx(1.5 / 5)
    assert s["reward_cases"] == {"cov-up": 1, "density-down": 1, "dist-up": 1, "none": 1, "object-lost": 1}
    assert s["thresholds"]["6"]["final"]["k"] == 1 and s["thresholds"]["8"]["final"]["k"] == 0
    assert s["object_lost"] == 1
    assert s["pushes_changed"]["k"] == 4 and s["pushes_changed"]["n"] == 5


def test_stage1_is_done_at_the_largest_evaluated_p(env):
    assert env.cfg.singulation_done_p == pytest.approx(0.10)
    far_push = pixel(-0.70, -0.20)  # empty corner: the push touches nothing
    env.reset(Stage.SINGULATION, cubes([(-0.55, 0.0), (-0.47, 0.0)]))  # 8 cm apart
    res = env.step(Action("push", *far_push, 4))
    assert env.singulation_success(0.06) and res.info["done_reason"] != "singulated"
    env.reset(Stage.SINGULATION, cubes([(-0.56, 0.0), (-0.44, 0.0)]))  # 12 cm apart
    res = env.step(Action("push", *far_push, 4))
    assert res.done and res.info["done_reason"] == "singulated"


def test_lost_object_reward_comes_first():
    before = ClutterFeatures(3, 2, 0.67, 0.05, 1e-4, 1e-5, 0)
    better = ClutterFeatures(2, 0, 0.0, 0.2, 1e-3, 1e-3, 0)  # one object fewer: "singulated"
    assert push_reward(before, better, True) == (1.0, "density-down")
    assert push_reward(before, better, True, lost=True) == (LOST_OBJECT_REWARD, "object-lost")
    assert vpg_push_reward(True, lost=True) == (LOST_OBJECT_REWARD, "object-lost")
    assert LOST_OBJECT_REWARD < -0.5  # below re-cluttering


def test_push_from_free_table_moves_a_block_and_from_on_top_does_not(env):
    x, y = -0.5, 0.0
    env.reset(Stage.SINGULATION, cubes([(x, y), (-0.65, 0.15)]))
    start = xy_of(env)
    # free table 3 cm behind the cube's centre (the patch clear of it), pushing along +x
    res = env.step(Action("push", *pixel(x - 0.035, y), 0))
    moved = np.linalg.norm(xy_of(env)[0] - start[0])
    assert res.info["changed"] and moved > 0.03
    env.reset(Stage.SINGULATION, cubes([(x, y), (-0.65, 0.15)]))
    res = env.step(Action("push", *pixel(x, y), 0))  # starts on top: slides over it
    assert np.linalg.norm(xy_of(env)[0] - start[0]) < 0.005
    assert not res.info["changed"]


def test_exploration_and_random_pushes_start_on_free_table_and_meet_an_object(env):
    obs = env.reset(Stage.SINGULATION)
    free = free_patch(obs.state.depth, env.cfg)
    pol, rng = RandomPolicy(env.cfg), np.random.default_rng(1)
    for _ in range(20):
        a = pol.act(obs, Stage.SINGULATION, rng)
        assert a.primitive == "push" and free[a.row, a.col]
        assert push_candidates(obs.state.depth, a.rotation, env.cfg)[a.row, a.col]
        assert obs.state.mask[a.row, a.col] == 0


def test_heuristic_plans_start_free_and_keep_objects_inside(env):
    obs = env.reset(Stage.SINGULATION)
    free = free_patch(obs.state.depth, env.cfg)
    plans = HeuristicPolicy(env.cfg).plans(obs)
    assert plans and all(p.score > 0 for p in plans)
    assert [p.score for p in plans] == sorted((p.score for p in plans), reverse=True)
    size = np.array([X1 - X0, Y1 - Y0])
    for p in plans:
        assert free[p.action.row, p.action.col]
        assert (p.predicted > 0.04).all() and (p.predicted < size - 0.04).all()


def test_oracle_lookahead_leaves_the_scene_as_it_was(env):
    obs = env.reset(Stage.SINGULATION)
    before = env.observation.object_poses.copy()
    import pybullet as pb

    poses0 = np.array([env.client.getBasePositionAndOrientation(b)[0] for b in env.bodies])
    oracle = OraclePolicy(env.cfg, candidates=4)
    a = oracle.act(obs, Stage.SINGULATION, np.random.default_rng(0), env)
    poses1 = np.array([env.client.getBasePositionAndOrientation(b)[0] for b in env.bodies])
    np.testing.assert_allclose(poses1, poses0, atol=1e-9)
    assert oracle.simulated == 4 and env.pushes == 0 and a.primitive == "push"
    np.testing.assert_allclose(env.observation.object_poses, before)
    assert pb.isConnected(env.client._client)


def test_oracle_score_never_prefers_a_lost_object():
    xy = np.array([[-0.6, 0.0], [-0.4, 0.0]])
    assert outcome_score(xy, np.array([True, False])) == -np.inf
    far = outcome_score(np.array([[-0.6, 0.0], [-0.45, 0.0]]), np.array([True, True]))
    near = outcome_score(np.array([[-0.6, 0.0], [-0.56, 0.0]]), np.array([True, True]))
    assert far > near + 40  # singulated at every p vs none


def _batch(states, next_states):
    b = states.shape[0]
    return make_batch(states, [Action("push", 1, 1, 0)] * b, torch.ones(b), next_states, torch.zeros(b))


def test_no_change_zeroes_the_future_term():
    torch.manual_seed(0)
    from sag.qnet import NetConfig, SagQNet

    net = SagQNet(NetConfig(trunk="small", heightmap_size=64, num_rotations=4)).eval()
    s = torch.zeros(2, 6, 64, 64)
    s2 = s.clone()
    s2[1, 3, :40, :40] = 0.05  # 1,600 height pixels moved by 5 cm in the second sample
    batch = _batch(s, s2)
    with_rule = td_targets(net, batch, 1, 0.5, no_change_zero_future=True)
    without = td_targets(net, batch, 1, 0.5, no_change_zero_future=False)
    assert with_rule[0].item() == pytest.approx(1.0)  # unchanged: the reward alone
    assert with_rule[1].item() == pytest.approx(without[1].item())
    assert without[0].item() != pytest.approx(1.0)


def test_the_cluster_ladder_picks_the_first_p_the_centres_do_not_meet():
    from sag.clutter import ladder_threshold

    two = np.array([[0.0, 0.0], [0.075, 0.0]])  # 7.5 cm apart
    assert ladder_threshold(two, 0.06, 0.10) == pytest.approx(0.08)
    assert ladder_threshold(two * 0.5, 0.06, 0.10) == pytest.approx(0.06)  # 3.75 cm: the first rung
    assert ladder_threshold(two * 2, 0.06, 0.10) == pytest.approx(0.10)  # apart at every rung: the top
    assert ladder_threshold(two[:1], 0.06, 0.10) == pytest.approx(0.10)
    with pytest.raises(ValueError, match="cluster_threshold"):
        EnvConfig(cluster_threshold=0.12)


def test_the_cluster_ladder_builds_the_state_and_reward_at_the_next_p():
    """Two cubes 8.5 cm apart: singulated at 6, 7 and 8 cm, so the ladder builds G at 9 cm, where
    they share an edge and m_t marks one of them; without it G at 6 cm has no edge.
    A push that separates them further pays density-down at the p of the state before."""
    cfg = EnvConfig(segmenter="ground-truth", num_objects=2, layout="packed", cluster_ladder=True)
    e = SagEnv(cfg, seed=0)
    try:
        obs = e.reset(Stage.SINGULATION, cubes([(-0.5425, 0.0), (-0.4575, 0.0)]))
        assert obs.threshold == pytest.approx(0.09)
        assert obs.features.edges == 1 and obs.state.cluttered.any()
        # push the right cube 10 cm further right: from free table left of it, along +x
        res = e.step(Action("push", *pixel(-0.50, 0.0), 0))
        assert res.observation.threshold == pytest.approx(0.10)
        assert res.info["reward_case"] == "density-down" and res.reward == pytest.approx(1.0)
    finally:
        e.close()
    flat = SagEnv(EnvConfig(segmenter="ground-truth", num_objects=2, layout="packed"), seed=0)
    try:
        obs = flat.reset(Stage.SINGULATION, cubes([(-0.5425, 0.0), (-0.4575, 0.0)]))
        assert obs.threshold == pytest.approx(0.06) and obs.features.edges == 0
    finally:
        flat.close()
