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

    cfg = load_config("deploy/configs/demo.yaml", [
        "actor.epsilon_start=1.0", "actor.epsilon_min=1.0", f"actor.explore_heuristic={share}",
        "actor.frame_pairs=false"])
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
