"""Who takes the actor's exploratory actions (actor.explore_heuristic), on a real SagEnv."""

from __future__ import annotations

import pytest

from sag.metrics import Metrics


def _count(m: Metrics, by: str) -> float:
    return m.registry.get_sample_value("sag_actor_exploratory_actions_total", {"by": by}) or 0.0


@pytest.mark.parametrize("share,want", [(0.0, "random"), (1.0, "heuristic")])
def test_exploration_is_random_or_scripted(make_bus, share, want):
    from actors.main import Actor, ActorMetrics
    from sag.config import load_config
    from sag.types import Stage

    cfg = load_config(
        "deploy/configs/demo.yaml",
        [
            "actor.epsilon_start=1.0",
            "actor.epsilon_min=1.0",
            f"actor.explore_heuristic={share}",
            "actor.frame_pairs=false",
        ],
    )
    m = Metrics("actor")
    actor = Actor(cfg, make_bus("actor", want), None, ActorMetrics(m))
    try:
        obs = actor.env.reset(Stage.SINGULATION)
        actions = [actor.choose(obs, int(Stage.SINGULATION)) for _ in range(5)]
        assert _count(m, want) == 5 and _count(m, "heuristic" if want == "random" else "random") == 0
        assert all(a.primitive == "push" for a in actions)
    finally:
        actor.close()


def test_explore_share_is_checked():
    from sag.sections.actor import ActorConfig

    with pytest.raises(ValueError, match="explore_heuristic"):
        ActorConfig(explore_heuristic=1.5)


def test_the_learner_clock_resumes_exploration_with_the_learners_step(make_bus):
    """actor.epsilon_clock = learner: epsilon follows the learner step the acting weights were
    published at (so a resumed run explores as far as its checkpoint), not the actor's own."""
    from actors.main import Actor, ActorMetrics
    from conftest import wait_for
    from sag.config import load_config
    from sag.types import Stage
    from sag.variables import WeightsServer
    from sag.weights import encode_state

    cfg = load_config(
        "deploy/configs/demo.yaml",
        [
            "actor.epsilon_start=0.5",
            "actor.epsilon_decay=0.999",
            "actor.epsilon_min=0.01",
            "actor.epsilon_clock=learner",
            "actor.frame_pairs=false",
            "actor.weights_wait_s=0",
        ],
    )
    m = Metrics("actor")
    actor = Actor(cfg, make_bus("actor", "clock"), None, ActorMetrics(m))
    srv = WeightsServer(make_bus("learner"))
    try:
        obs = actor.env.reset(Stage.SINGULATION)
        actor.choose(obs, int(Stage.SINGULATION))
        assert m.registry.get_sample_value("sag_actor_epsilon") == pytest.approx(0.5)
        srv.publish(encode_state(actor.net), stage=1, learner_step=1000)
        assert wait_for(lambda: (actor._maybe_switch_weights(), actor.acting_version)[1] >= 1, 10)
        assert actor.acting_step == 1000
        actor.choose(obs, int(Stage.SINGULATION))
        assert m.registry.get_sample_value("sag_actor_epsilon") == pytest.approx(0.5 * 0.999**1000)
    finally:
        actor.close()


def test_the_epsilon_clock_is_checked():
    from sag.sections.actor import ActorConfig

    with pytest.raises(ValueError, match="epsilon_clock"):
        ActorConfig(epsilon_clock="wall")


def test_push_mask_movable_keeps_the_greedy_push_and_its_bootstrap_among_movable_pushes(make_bus):
    """actor.push_mask = movable: the greedy push is the best Q among pushes that can move
    something (free-table start, stroke meeting an object), and next_q is the max over them."""
    import numpy as np

    from actors.main import Actor, ActorMetrics
    from actors.policy import keep_movable
    from actors.sim.pushes import movable_pushes
    from sag.config import load_config
    from sag.types import Stage

    cfg = load_config(
        "deploy/configs/demo.yaml",
        ["actor.epsilon_start=0.0", "actor.epsilon_min=0.0", "actor.push_mask=movable", "actor.frame_pairs=false"],
    )
    actor = Actor(cfg, make_bus("actor", "movable"), None, ActorMetrics(Metrics("actor")))
    try:
        obs = actor.env.reset(Stage.SINGULATION)
        movable = movable_pushes(obs.state.depth, cfg.env)
        assert 0 < movable.sum() < movable.size
        push_q, grasp_q = actor._q_maps(obs)
        push_q = push_q.copy()
        push_q[~movable] = 100.0  # the network prefers a push that moves nothing
        a = actor.choose(obs, int(Stage.SINGULATION), (push_q, grasp_q))
        assert movable[a.rotation, a.row, a.col]
        assert actor.stage_max((push_q, grasp_q), 1, movable) == push_q[movable].max() < 100.0
        assert actor.stage_max((push_q, grasp_q), 1) == 100.0
    finally:
        actor.close()
    q = np.zeros((2, 3, 3))
    assert keep_movable(q, np.zeros((2, 3, 3), bool)) is q  # no movable push: the network's own argmax
