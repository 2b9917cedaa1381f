"""Who takes the actor's exploratory actions (actor.explore_heuristic), on a real SagEnv."""

from __future__ import annotations

import pytest

from sag.metrics import Metrics


def _count(m: Metrics, by: str) -> float:
    return m.registry.get_sample_value("sag_actor_exploratory_actions_total", {"by": by}) or 0.0


class _Captured(Exception):
    pass


def _published(make_bus, cfg, name: str) -> list:
    """Run an actor of ``cfg`` to its ``actor.max_steps`` and return the transitions it published."""
    import threading

    from actors.main import Actor, ActorMetrics

    actor = Actor(cfg, make_bus("actor", name), None, ActorMetrics(Metrics("actor")))
    sent = []
    write = actor.writer.write
    actor.writer.write = lambda t, *a, **k: (sent.append(t), write(t, *a, **k))[1]
    try:
        actor.run(threading.Event())
    finally:
        actor.close()
    return sent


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
        actions, demos = [], []
        for _ in range(5):
            actions.append(actor.choose(obs, int(Stage.SINGULATION)))
            demos.append(actor.demo)
        assert _count(m, want) == 5 and _count(m, "heuristic" if want == "random" else "random") == 0
        assert all(a.primitive == "push" for a in actions)
        # a packed pile always gives the heuristic a plan: its pushes are demonstrations
        assert demos == [want == "heuristic"] * 5
        sent = []

        def capture(t, *args):  # the transition as the actor would publish it, then stop
            sent.append(t)
            raise _Captured

        actor.writer.write = capture
        result = actor.env.step(actions[0])
        with pytest.raises(_Captured):
            actor._emit(obs, actions[0], result, int(Stage.SINGULATION), 0, demo=demos[0])
        assert sent[0].demo is (want == "heuristic")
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
        q = _greedy_and_bootstrap_stay_in(actor, obs, movable)  # the network prefers a push that moves nothing
        assert actor.stage_max(q, 1) == 100.0
    finally:
        actor.close()
    q = np.zeros((2, 3, 3))
    assert keep_movable(q, np.zeros((2, 3, 3), bool)) is q  # no movable push: the network's own argmax


@pytest.mark.parametrize("edge", [0.05, 0.10])
def test_ends_inside_is_the_stroke_end_push_edge_margin_from_the_edge(edge):
    """push_mask = inside: a start is kept when start + push_length along the rotation lies
    at least env.push_edge_margin inside the workspace (the heightmap's border)."""
    from actors.sim.pushes import ends_inside
    from sag.sections.env import EnvConfig

    cfg = EnvConfig(push_edge_margin=edge)
    n = cfg.heightmap_size
    m = ends_inside((n, n), cfg)
    length, margin = cfg.push_length / cfg.heightmap_resolution, edge / cfg.heightmap_resolution
    mid = n // 2
    # rotation 0 pushes along +column: the last start column is n - margin - length
    cols = m[0, mid].nonzero()[0]
    assert cols[0] == 0 and abs(cols[-1] + 0.5 + length - (n - margin)) <= 1.0
    # rotation k/4 pushes along +row, k/2 along -column
    rows = m[cfg.num_rotations // 4, :, mid].nonzero()[0]
    assert rows[0] == 0 and abs(rows[-1] + 0.5 + length - (n - margin)) <= 1.0
    cols = m[cfg.num_rotations // 2, mid].nonzero()[0]
    assert cols[-1] == n - 1 and abs(cols[0] + 0.5 - length - margin) <= 1.0
    # a start at the centre ends inside whatever the rotation; a corner start pushing out does not
    assert m[:, mid, mid].all() and not m[0, mid, n - 1]
    # a wider margin keeps a strict subset of the default's starts
    if edge > EnvConfig().push_edge_margin:
        default = ends_inside((n, n), EnvConfig())
        assert not (m & ~default).any() and (default & ~m).any()


def test_push_edge_margin_outside_the_workspace_is_refused():
    from sag.sections.env import EnvConfig

    for bad in (-0.01, 0.3):
        with pytest.raises(ValueError, match="push_edge_margin"):
            EnvConfig(push_edge_margin=bad)


def test_push_mask_inside_keeps_greedy_and_random_pushes_off_the_edge(make_bus):
    """push_mask = inside: the greedy push, its bootstrap and the uniform exploration stay among
    the movable pushes whose stroke ends 5 cm inside the edge."""
    import numpy as np

    from actors.main import Actor, ActorMetrics
    from actors.sim.pushes import allowed_pushes, ends_inside, movable_pushes
    from sag.config import load_config
    from sag.types import Stage

    base = ["actor.frame_pairs=false", "actor.push_mask=inside", "actor.explore_heuristic=0.0"]
    cfg = load_config("deploy/configs/demo.yaml", base + ["actor.epsilon_start=0.0", "actor.epsilon_min=0.0"])
    actor = Actor(cfg, make_bus("actor", "inside"), None, ActorMetrics(Metrics("actor")))
    try:
        obs = actor.env.reset(Stage.SINGULATION)
        allowed = allowed_pushes(obs.state.depth, cfg.env, "inside")
        assert np.array_equal(
            allowed, movable_pushes(obs.state.depth, cfg.env) & ends_inside(allowed.shape[1:], cfg.env)
        )
        _greedy_bootstrap_and_exploration_stay_in(actor, obs, allowed)
    finally:
        actor.close()
    with pytest.raises(ValueError, match="push_mask"):
        allowed_pushes(np.zeros((4, 4)), cfg.env, "edge")


def test_the_random_floor_at_push_mask_inside_draws_from_the_same_set():
    """sag eval singulation --policy random --push-mask inside: uniform over the pushes an
    `inside` policy may take (the floor measured at the learned policy's own mask)."""
    import numpy as np

    from actors.sim.env import SagEnv
    from actors.sim.pushes import allowed_pushes
    from lab.evaluation.common import env_config
    from lab.evaluation.policies import PolicySpec, build
    from sag.types import Stage

    cfg = env_config(None)
    env = SagEnv(cfg, seed=5)
    try:
        obs = env.reset(Stage.SINGULATION)
        policy = build(PolicySpec("random", push_mask="inside"), cfg)
        allowed = allowed_pushes(obs.state.depth, cfg, "inside")
        rng = np.random.default_rng(0)
        for _ in range(10):
            a = policy.act(obs, rng).action
            assert allowed[a.rotation, a.row, a.col]
    finally:
        env.close()


def test_push_mask_contact_keeps_pushes_whose_finger_meets_an_object_soon():
    """push_mask = contact: inside pushes whose swept finger meets an object within CONTACT_M of
    the start; a push that first crosses free table for longer is left out."""
    import numpy as np

    from actors.sim.pushes import CONTACT_M, allowed_pushes, direction, swept_hits
    from lab.evaluation.common import env_config

    cfg = env_config(None)
    n = cfg.heightmap_size
    height = np.zeros((n, n), np.float32)
    c = n // 2
    height[c - 10 : c + 10, c - 10 : c + 10] = 0.04  # one 4 cm block in the middle
    inside = allowed_pushes(height, cfg, "inside")
    contact = allowed_pushes(height, cfg, "contact")
    assert contact.any() and not (contact & ~inside).any()  # a subset of inside
    assert contact.sum() < 0.6 * inside.sum()
    reach = swept_hits(height > cfg.component_height, 0, cfg, CONTACT_M)
    assert np.array_equal(contact[0], inside[0] & reach)
    # along rotation 0, a start 2 cm behind the block is a contact push, 8 cm behind only inside
    d = direction(0, cfg.num_rotations)
    assert tuple(d.round(6)) == (0.0, 1.0)  # rotation 0 pushes along the columns
    near = c - 10 - int(round(0.02 / cfg.heightmap_resolution))
    far = c - 10 - int(round(0.08 / cfg.heightmap_resolution))
    assert contact[0, c, near] and inside[0, c, far] and not contact[0, c, far]


def test_continuing_stage1_bootstraps_across_resets(make_bus):
    """actor.continuing: a Stage I episode the env ends at max-pushes goes out with done false
    and max Q over its final observation; without it, done and no next_q."""
    import math

    from sag.config import load_config

    for continuing in (True, False):
        cfg = load_config(
            "deploy/configs/demo.yaml",
            [
                "actor.frame_pairs=false",
                "actor.stage=1",
                "env.max_pushes=1",
                "actor.max_steps=2",
                "actor.weights_wait_s=0.1",
                f"actor.continuing={str(continuing).lower()}",
            ],
        )
        sent = _published(make_bus, cfg, f"cont-{continuing}")
        assert len(sent) == 2
        for t in sent:
            if continuing:
                assert t.done is False and t.next_q is not None and math.isfinite(t.next_q)
            else:
                assert t.done is True and t.next_q is None


@pytest.mark.parametrize("mode", ["mask_all", "mask_one"])
def test_the_q_filter_keeps_pushes_whose_stroke_meets_the_mask(make_bus, mode):
    """actor.q_filter with push_mask inside (SaG-maskall / maskone): a free-table start is never
    on h_t, so the filter keeps the allowed pushes whose stroke meets h_t (m_t); the greedy
    push, its bootstrap and the uniform exploration all stay in that set, which is neither
    empty nor the whole allowed set."""
    import numpy as np

    from actors.main import Actor, ActorMetrics
    from actors.sim.pushes import allowed_pushes, filter_pushes, swept_hits
    from sag.config import load_config
    from sag.types import Stage

    base = [
        "actor.frame_pairs=false",
        "actor.push_mask=inside",
        "actor.explore_heuristic=0.0",
        f"actor.q_filter={mode}",
    ]
    cfg = load_config("deploy/configs/demo.yaml", base + ["actor.epsilon_start=0.0", "actor.epsilon_min=0.0"])
    actor = Actor(cfg, make_bus("actor", mode), None, ActorMetrics(Metrics("actor")))
    try:
        obs = actor.env.reset(Stage.SINGULATION)
        mask = obs.state.mask if mode == "mask_all" else obs.state.cluttered
        allowed = allowed_pushes(obs.state.depth, cfg.env, "inside")
        kept = actor.movable(obs)
        assert kept.any() and (kept <= allowed).all()
        if mode == "mask_one":  # one object of several: some allowed pushes miss it
            assert kept.sum() < allowed.sum()
        hits = np.stack([swept_hits(mask > 0, r, cfg.env) for r in range(cfg.env.num_rotations)])
        assert np.array_equal(kept, allowed & hits)
        assert not np.broadcast_to(mask > 0, kept.shape)[kept].any()  # the starts are on free table, off the mask
        _greedy_bootstrap_and_exploration_stay_in(actor, obs, kept)
    finally:
        actor.close()
    empty = np.zeros((4, 4), np.uint8)
    some = np.ones((cfg.env.num_rotations, 4, 4), bool)
    assert filter_pushes(some, empty, mode, cfg.env) is some  # an empty mask filters nothing
    assert filter_pushes(None, empty + 1, mode, cfg.env) is None
    assert filter_pushes(some, empty + 1, "none", cfg.env) is some


def _greedy_and_bootstrap_stay_in(actor, obs, allowed):
    """With Q-maps preferring a push outside ``allowed`` (100 there), the greedy push and the
    bootstrap max of ``actor`` on ``obs`` lie in ``allowed``; returns those Q-maps."""
    from sag.types import Stage

    push_q, grasp_q = actor._q_maps(obs)
    push_q = push_q.copy()
    push_q[~allowed] = 100.0
    a = actor.choose(obs, int(Stage.SINGULATION), (push_q, grasp_q))
    assert allowed[a.rotation, a.row, a.col]
    assert actor.stage_max((push_q, grasp_q), 1, allowed) == push_q[allowed].max() < 100.0
    return push_q, grasp_q


def _greedy_bootstrap_and_exploration_stay_in(actor, obs, allowed) -> None:
    """As :func:`_greedy_and_bootstrap_stay_in`, and ten uniform exploratory pushes too."""
    from sag.types import Stage

    _greedy_and_bootstrap_stay_in(actor, obs, allowed)
    actor.acfg = type(actor.acfg)(**{**actor.acfg.__dict__, "epsilon_start": 1.0, "epsilon_min": 1.0})
    for _ in range(10):
        a = actor.choose(obs, int(Stage.SINGULATION))
        assert allowed[a.rotation, a.row, a.col]


@pytest.mark.parametrize("heuristic", [True, False])
def test_published_transitions_say_whether_the_heuristic_planned_them(make_bus, heuristic):
    """Transition.demo through the run loop (the step held for its next_q, the terminal step):
    every push of an all-heuristic exploration is a demonstration, no greedy push is."""

    from sag.config import load_config

    eps = "1.0" if heuristic else "0.0"
    cfg = load_config(
        "deploy/configs/demo.yaml",
        [
            "actor.frame_pairs=false",
            "actor.stage=1",
            "env.max_pushes=2",
            "actor.max_steps=3",
            "actor.weights_wait_s=0.1",
            f"actor.epsilon_start={eps}",
            f"actor.epsilon_min={eps}",
            "actor.explore_heuristic=1.0",
        ],
    )
    sent = _published(make_bus, cfg, f"demo-{heuristic}")
    assert len(sent) == 3 and any(t.next_q is not None for t in sent)
    assert [t.demo for t in sent] == [heuristic] * 3
