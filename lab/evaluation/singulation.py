"""Singulation evaluation (paper section 5.2, Fig. diff_thresh / Fig. bs).

Each committed trial (``actors/testcases/singulation-6.jsonl``: 6 toy blocks packed) is
loaded into a Stage I :class:`~actors.sim.env.SagEnv`; the policy pushes up to
``max_pushes`` (8) times. The paper's test: a trial succeeds at p when all N objects are on
the table, every pairwise ground-truth distance is above p and d(G) = 0 within 8 pushes
(:meth:`SagEnv.singulation_success`); the first push count n at which it holds is recorded
per p. Pushing goes on until the largest p is reached or the budget is spent.

**A lost object fails the trial at every p** (``end_reason: object-lost``), also at a p it
had reached before the loss: the paper needs *all* objects singulated, and an object that
left the workspace is not singulated (the stricter reading; ``reached_before_loss`` keeps
what was reached, for the record). ``objects_per_push`` logs how many objects were on the
table after each push. The success rate after n pushes is the fraction of trials whose
first success came at a push <= n.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from lab.evaluation.common import TESTCASES, env_config, env_dict, init_worker, worker
from lab.evaluation.parallel import run_parallel
from lab.evaluation.stats import rate

THRESHOLDS_CM = (6, 7, 8, 9, 10)
MAX_PUSHES = 8
DEFAULT_TRIALS = TESTCASES / "singulation-6.jsonl"
_CONTINUE = ("", "singulated", "max-pushes")


def trial_seed(base: int, index: int) -> int:
    """The seed of trial ``index`` (env noise and policy randomness)."""
    return int(base) * 100_003 + int(index)


def honest_firsts(reached: dict[str, int | None], lost: int) -> dict[str, int | None]:
    """The first successful push per p, or None at every p when an object was lost."""
    return {k: None for k in reached} if lost else dict(reached)


def run_trial(job: tuple[int, str, int, int]) -> dict[str, Any]:
    """One trial in this worker's env: ``(index, test case JSON, seed, max pushes)``."""
    from actors.sim.env import SagEnv
    from actors.sim.testcases import TestCase
    from sag.types import Stage

    index, line, seed, max_pushes = job
    w = worker()
    tc = TestCase.from_json(line)
    env = SagEnv(w["env_cfg"], seed=seed, actor_id=f"eval-{index}")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    first: dict[str, int | None] = {str(p): None for p in THRESHOLDS_CM}
    reason, pushes = "", 0
    try:
        obs = env.reset(Stage.SINGULATION, tc)

        def check(n: int) -> None:
            for p in THRESHOLDS_CM:
                if first[str(p)] is None and env.singulation_success(p / 100.0):
                    first[str(p)] = n

        start = len(env.bodies)
        present: list[int] = []
        changed: list[bool] = []
        rewards: list[float] = []
        cases: list[str] = []
        check(0)
        while pushes < max_pushes and any(v is None for v in first.values()):
            acted = w["policy"].act(obs, rng, env)
            res = env.step(acted.action)
            pushes += 1
            obs = res.observation
            present.append(int(res.info["objects_present"]))
            changed.append(bool(res.info["changed"]))
            rewards.append(float(res.reward))
            cases.append(str(res.info.get("reward_case", "")))
            check(pushes)
            reason = res.info.get("done_reason", "")
            if res.done and reason not in _CONTINUE:
                break
        objects = len(env.bodies)
        lost = len(env.lost)
    finally:
        env.close()
    reached = dict(first)
    return {
        "index": index,
        "name": tc.name,
        "seed": seed,
        "first_success": honest_firsts(reached, lost),
        "pushes": pushes,
        "end_reason": reason or ("all-thresholds" if pushes < max_pushes else "budget"),
        "objects_start": start,
        "objects_left": objects,
        "objects_lost": lost,
        "objects_per_push": present,
        "changed_per_push": changed,
        "rewards_per_push": rewards,
        "reward_cases_per_push": cases,
        "reached_before_loss": reached if lost else None,
        "seconds": round(time.perf_counter() - t0, 3),
    }


def aggregate(trials: list[dict[str, Any]], max_pushes: int = MAX_PUSHES) -> dict[str, Any]:
    """Per threshold: success rate (with Wilson 95 % interval) after each push count."""
    n = len(trials)
    per: dict[str, Any] = {}
    for p in THRESHOLDS_CM:
        firsts = [t["first_success"][str(p)] for t in trials]
        curve = [rate(sum(1 for f in firsts if f is not None and f <= k), n) for k in range(1, max_pushes + 1)]
        per[str(p)] = {
            "p_cm": p,
            "curve": curve,
            "final": curve[-1],
            "initially_singulated": sum(1 for f in firsts if f == 0),
        }
    mean_curve = [float(np.mean([per[str(p)]["curve"][k]["rate"] for p in THRESHOLDS_CM])) for k in range(max_pushes)]
    pushes = sum(len(t.get("changed_per_push", [])) for t in trials)
    changing = sum(sum(t.get("changed_per_push", [])) for t in trials)
    paid = [r for t in trials for r in t.get("rewards_per_push", [])]
    cases: dict[str, int] = {}
    for t in trials:
        for c in t.get("reward_cases_per_push", []):
            cases[c] = cases.get(c, 0) + 1
    return {
        "n": n,
        "pushes": list(range(1, max_pushes + 1)),
        "thresholds": per,
        "mean_over_p": mean_curve,
        "object_lost": sum(1 for t in trials if t.get("objects_lost", 0) > 0),
        "pushes_executed": pushes,
        "pushes_changed": rate(changing, pushes) if pushes else None,
        # what the env's R_p paid these pushes (the reward the policy is trained on, for the
        # reward audit: does it pay this policy's pushes more than another's?)
        "reward_per_push": float(np.mean(paid)) if paid else None,
        "reward_cases": dict(sorted(cases.items())),
    }


def run_key(policy: dict[str, Any], env: dict[str, Any], max_pushes: int) -> str:
    """A short digest of what decides a trial's outcome besides its case and seed: the policy
    spec with its checkpoint's contents (sha256) in place of the path, the env and the push
    budget. ``--resume`` reuses only logged trials of the same key."""
    spec = dict(policy)
    digest = lambda path: hashlib.sha256(Path(path).read_bytes()).hexdigest()  # noqa: E731
    for k in ("checkpoint", "grasp_checkpoint"):
        if spec.get(k):
            spec[k] = digest(spec[k])
    if spec.get("push_ensemble"):
        spec["push_ensemble"] = [digest(x) for x in spec["push_ensemble"]]
    else:  # the keys of the trials logged before the field existed stay valid
        spec.pop("push_ensemble", None)
    if spec.get("push_views", "none") == "none":
        spec.pop("push_views", None)
    blob = json.dumps({"policy": spec, "env": env, "max_pushes": max_pushes}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _note(done: list) -> str:
    ok = sum(1 for t in done if t["first_success"][str(THRESHOLDS_CM[0])] is not None)
    return f"success@{THRESHOLDS_CM[0]}cm {ok}/{len(done)}"


def evaluate(
    policy_spec,
    trials_path: str | None = None,
    trials: int | None = None,
    workers: int = 1,
    config: str | None = None,
    sets=(),
    seed: int = 0,
    max_pushes: int = MAX_PUSHES,
    log_path: str | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Run the trials and return the JSON-ready result.

    ``log_path``: each finished trial is appended there as one JSON line (a partial
    result survives an interrupted run); ``resume`` keeps the trials already logged
    there with the same index, seed and :func:`run_key` (the same policy, checkpoint
    contents, env and push budget) and runs only the others: a log of another checkpoint
    or env, or one written before the key existed, is run again, not reused.
    """
    from actors.sim.testcases import load_testcases
    from sag.types import Stage

    path = str(trials_path or DEFAULT_TRIALS)
    cases = load_testcases(path)
    if trials is not None:
        cases = cases[:trials]
    cfg = env_config(config, sets)
    jobs = [(i, tc.to_json(), trial_seed(seed, i), max_pushes) for i, tc in enumerate(cases)]
    t0 = time.perf_counter()
    on_result = None
    done: dict[int, dict] = {}
    key = run_key(policy_spec.to_dict(), env_dict(cfg), max_pushes)
    stale = 0
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        if resume and Path(log_path).is_file():
            seeds = {j[0]: j[2] for j in jobs}
            for line in Path(log_path).read_text().splitlines():
                try:
                    r = json.loads(line)
                except ValueError:
                    continue  # a line cut by the interruption
                if not isinstance(r, dict) or seeds.get(r.get("index")) != r.get("seed"):
                    continue
                if r.get("run_key") == key:
                    done[r["index"]] = r
                else:
                    stale += 1
            if stale:
                print(
                    f"resume: {stale} logged trial(s) of another policy, checkpoint, env or push budget "
                    f"(or without a run key) are run again",
                    file=sys.stderr,
                )
        Path(log_path).write_text("".join(json.dumps(r) + "\n" for r in done.values()))

        def on_result(r):
            with open(log_path, "a") as f:
                f.write(json.dumps({**r, "run_key": key}) + "\n")

    todo = [j for j in jobs if j[0] not in done]
    fresh = (
        run_parallel(
            run_trial,
            todo,
            workers,
            f"singulation {policy_spec.label}",
            initializer=init_worker,
            initargs=(policy_spec.to_dict(), env_dict(cfg)),
            note=_note,
            on_result=on_result,
        )
        if todo
        else []
    )
    by_index = {**done, **{r["index"]: {**r, "run_key": key} for r in fresh}}
    results = [by_index[j[0]] for j in jobs]
    policy_info = {}
    if policy_spec.name == "sag":
        from lab.evaluation.policies import build

        policy_info = build(policy_spec).info
    return {
        "kind": "singulation",
        "policy": policy_spec.label,
        "policy_spec": policy_spec.to_dict(),
        "policy_info": policy_info,
        "trials_file": path,
        "stage": int(Stage.SINGULATION),
        "config": config or "deploy/configs/cpu.yaml (default)",
        "env": env_dict(cfg),
        "seed": seed,
        "seeds": [j[2] for j in jobs],
        "workers": workers,
        "max_pushes": max_pushes,
        "resumed_trials": len(done),
        "run_key": key,
        "seconds": round(time.perf_counter() - t0, 1),
        "summary": aggregate(results, max_pushes),
        "trials": results,
    }
