"""Clearing the table (paper Stage III, VPG's test): ``sag eval clear``.

Each committed clutter trial (``actors/testcases/clear-6.jsonl`` / ``clear-10.jsonl``: VPG's
blocks dropped at random, :data:`actors.sim.testcases.DEFAULT_SETS`) is loaded and the policy
acts until the table is clear or the run gives up. Modes:

* ``sag`` (Stage III, :class:`~sag.types.Stage.COORDINATION`): the env asks for a push while
  d(G) > 0 at the env's ``cluster_threshold`` and fewer than ``max_pushes`` pushes since the last
  grasp, for a grasp otherwise; the policy acts with the primitive asked for.
* ``grasp-only`` (:class:`~sag.types.Stage.GRASPING` on the same clutter): every action a grasp.
* ``vpg`` (Stage III with ``env.primitive_choice: policy``): every step may be a push or a grasp;
  a network takes the primitive whose best action has the higher Q (VPG), the heuristic SaG's
  rule, the random policy either with probability 1/2.

A run ends when no object is left (every one grasped), an object is lost (pushed off the
table: a failed run), ``max_actions`` actions were taken, or (VPG's rule) more than
``max_failures`` consecutive grasp attempts failed. VPG's metrics (Zeng et al. 2018, section
"Evaluation metrics"), each with its 95 % Wilson interval where it is a rate:

* **completion**: runs that removed every object (none lost) / runs;
* **grasp success**: successful grasps / grasp attempts, pooled over every run;
* **action efficiency**: objects removed / actions, pooled over the completed runs (VPG: "# of
  objects / # of actions before completion"); also over every run, for the record.

The stricter readings chosen here (VPG is silent): an object removed together with another
(two in one grasp) counts as two objects removed but one grasp success; a run that loses an
object is not complete whatever it removed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from lab.evaluation.common import TESTCASES, env_config, env_dict, init_worker, worker
from lab.evaluation.parallel import run_parallel
from lab.evaluation.stats import rate

MODES = ("sag", "grasp-only", "vpg")
MAX_FAILURES = 10  #: VPG: a run fails after more than this many consecutive failed grasps


def trial_seeds(seed: int, n: int) -> list[int]:
    """The env / policy seed of each of ``n`` runs of an evaluation at ``seed``."""
    return [int(seed) * 1_000_003 + 70_000 + i for i in range(n)]


def run_trial(job: tuple[int, str, int, str, int, int]) -> dict[str, Any]:
    """One run: ``(index, test case JSON, seed, mode, max actions, max consecutive failures)``."""
    from actors.sim.env import SagEnv
    from actors.sim.testcases import TestCase
    from sag.types import GRASP, Stage

    index, line, seed, mode, max_actions, max_failures = job
    w = worker()
    tc = TestCase.from_json(line)
    env = SagEnv(w["env_cfg"], seed=seed, actor_id=f"clear-{index}")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    stage = Stage.GRASPING if mode == "grasp-only" else Stage.COORDINATION
    actions: list[str] = []
    grasps = successes = failures_in_row = blocked = 0
    reason = ""
    try:
        obs = env.reset(stage, tc)
        start = len(env.bodies)
        while True:
            if not env.bodies:
                reason = "cleared"
                break
            if env.lost:
                reason = "object-lost"
                break
            if len(actions) >= max_actions:
                reason = "action-limit"
                break
            if failures_in_row > max_failures:
                reason = "consecutive-failures"
                break
            acted = w["policy"].act(obs, rng, env)
            res = env.step(acted.action)
            actions.append(acted.action.primitive)
            if acted.action.primitive == GRASP:
                grasps += 1
                ok = bool(res.success)
                successes += ok
                failures_in_row = 0 if ok else failures_in_row + 1
            else:
                blocked += bool(res.info.get("blocked"))
            obs = res.observation
            why = res.info.get("done_reason", "")
            if res.done and why not in ("workspace-empty", "object-lost"):
                # the env's own ends (few occupied pixels, its step limit, VPG's no-change rule)
                # with objects still on the table: the run gives up there
                reason = "cleared" if not env.bodies else why
                break
        left, lost = len(env.bodies), len(env.lost)
    finally:
        env.close()
    removed = start - left - lost
    return {
        "index": index,
        "name": tc.name,
        "seed": seed,
        "objects_start": start,
        "objects_removed": removed,
        "objects_left": left,
        "objects_lost": lost,
        "completed": left == 0 and lost == 0,
        "end_reason": reason,
        "actions": len(actions),
        "pushes": actions.count("push"),
        "pushes_blocked": blocked,  # stopped in their descent or stroke (env.push_collision_stop)
        "grasps": grasps,
        "grasp_successes": successes,
        "primitives": "".join("p" if a == "push" else "g" for a in actions),
        "seconds": round(time.perf_counter() - t0, 3),
    }


def aggregate(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """VPG's three metrics over ``trials`` (see the module docstring)."""
    done = [t for t in trials if t["completed"]]
    grasps = sum(t["grasps"] for t in trials)
    successes = sum(t["grasp_successes"] for t in trials)
    done_actions = sum(t["actions"] for t in done)
    all_actions = sum(t["actions"] for t in trials)
    reasons: dict[str, int] = {}
    for t in trials:
        reasons[t["end_reason"]] = reasons.get(t["end_reason"], 0) + 1
    return {
        "n": len(trials),
        "completion": rate(len(done), len(trials)),
        "grasp_success": rate(successes, grasps),
        "action_efficiency": (sum(t["objects_removed"] for t in done) / done_actions) if done_actions else None,
        "action_efficiency_all_runs": (
            (sum(t["objects_removed"] for t in trials) / all_actions) if all_actions else None
        ),
        "objects_removed": sum(t["objects_removed"] for t in trials),
        "objects_start": sum(t["objects_start"] for t in trials),
        "objects_lost": sum(t["objects_lost"] for t in trials),
        "actions": all_actions,
        "pushes": sum(t["pushes"] for t in trials),
        "grasps": grasps,
        "end_reasons": dict(sorted(reasons.items())),
    }


def evaluate(
    policy_spec,
    trials_path: str | None = None,
    trials: int | None = None,
    workers: int = 1,
    config: str | None = None,
    sets=(),
    seed: int = 0,
    mode: str = "sag",
    max_actions: int | None = None,
    max_failures: int = MAX_FAILURES,
) -> dict[str, Any]:
    """Run the clutter trials of ``trials_path`` (default ``clear-6.jsonl``) with the policy."""
    from actors.sim.testcases import load_testcases
    from sag.types import Stage

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    path = Path(trials_path) if trials_path else TESTCASES / "clear-6.jsonl"
    cases = load_testcases(path)[:trials] if trials else load_testcases(path)
    if not cases:
        raise ValueError(f"no test cases in {path}")
    n_obj = max(len(c.objects) for c in cases)
    kinds = {c.object_set for c in cases}
    if len(kinds) != 1:
        raise ValueError(f"{path} mixes object sets {sorted(kinds)}")
    if mode == "vpg":
        sets = [*sets, "env.primitive_choice=policy"]
    cfg = env_config(config, sets, num_objects=n_obj, object_set=kinds.pop())
    limit = max_actions if max_actions is not None else 3 * n_obj + cfg.max_pushes  # see --max-actions
    if limit < 1 or max_failures < 0:
        raise ValueError(f"max_actions must be >= 1 and max_failures >= 0, got {limit}, {max_failures}")
    seeds = trial_seeds(seed, len(cases))
    jobs = [(i, c.to_json(), s, mode, limit, max_failures) for i, (c, s) in enumerate(zip(cases, seeds))]
    t0 = time.perf_counter()
    out = run_parallel(
        run_trial,
        jobs,
        workers,
        f"clear {policy_spec.label} ({mode})",
        initializer=init_worker,
        initargs=(policy_spec.to_dict(), env_dict(cfg)),
    )
    out.sort(key=lambda t: t["index"])
    return {
        "kind": "clear",
        "policy": policy_spec.label,
        "policy_spec": policy_spec.to_dict(),
        "mode": mode,
        "stage": int(Stage.GRASPING if mode == "grasp-only" else Stage.COORDINATION),
        "trials_file": str(path),
        "max_actions": limit,
        "max_failures": max_failures,
        "gripper": cfg.gripper,
        "object_set": cfg.object_set,
        "config": config or "deploy/configs/cpu.yaml (default)",
        "env": env_dict(cfg),
        "seed": seed,
        "seeds": seeds,
        "workers": workers,
        "seconds": round(time.perf_counter() - t0, 1),
        "summary": aggregate(out),
        "trials": out,
    }
