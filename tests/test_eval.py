"""sag eval / sag show / sag report: outputs, interval arithmetic, metric wiring."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lab.evaluation.stats import wilson

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ Wilson interval
@pytest.mark.parametrize(
    "k, n, lo, hi",
    [
        # hand-computed with z = 1.96: centre = (k/n + z^2/2n) / (1 + z^2/n),
        # half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n)
        (8, 10, 0.4902, 0.9433),
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (50, 100, 0.4038, 0.5962),
        (1, 3, 0.0615, 0.7923),
    ],
)
def test_wilson_matches_hand_computed(k, n, lo, hi):
    got = wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_edge_cases():
    assert wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson(4, 3)


def test_parallel_spawn_keeps_job_order():
    from lab.evaluation.parallel import run_parallel

    assert run_parallel(abs, [-3, 1, -2, 5], 2, "test") == [3, 1, 2, 5]


def _failing_init(path: str) -> None:
    raise FileNotFoundError(path)


def test_parallel_initializer_error_is_raised_not_a_hang():
    """multiprocessing.Pool respawns workers whose initializer raises, forever: the error
    (a bad checkpoint, say) must reach the caller instead."""
    from lab.evaluation.parallel import run_parallel

    with pytest.raises(FileNotFoundError, match="no-such.pt"):
        run_parallel(abs, [1, 2], 2, "test", initializer=_failing_init, initargs=("no-such.pt",))


# ------------------------------------------------------------------ singulation
PUSHES = 3  #: push budget of the test trials (the real evaluation: 8); keeps the test short


@pytest.fixture(scope="module")
def singulation_runs(tmp_path_factory):
    from lab.evaluate import main

    out = tmp_path_factory.mktemp("sing")
    for policy in ("random", "heuristic"):
        assert (
            main(
                [
                    "singulation",
                    "--policy",
                    policy,
                    "--trials",
                    "3",
                    "--workers",
                    "1",
                    "--max-pushes",
                    str(PUSHES),
                    "--out",
                    str(out),
                    "--seed",
                    "1",
                ]
            )
            == 0
        )
    return out


@pytest.mark.parametrize("policy", ["random", "heuristic"])
def test_singulation_writes_json_table_plots(singulation_runs, policy):
    out = singulation_runs
    r = json.loads((out / f"singulation-{policy}.json").read_text())
    assert (out / f"singulation-{policy}.md").read_text().count(f"| {policy} | 3 |") == 1
    for png in (f"singulation-{policy}-thresholds.png", f"singulation-{policy}-mean.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    s = r["summary"]
    assert s["n"] == 3 and len(r["trials"]) == 3 and len(r["seeds"]) == 3
    assert [t["seed"] for t in r["trials"]] == r["seeds"]
    assert set(s["thresholds"]) == {"6", "7", "8", "9", "10"}
    for p, d in s["thresholds"].items():
        rates = [c["rate"] for c in d["curve"]]
        assert len(rates) == PUSHES and all(0.0 <= v <= 1.0 for v in rates)
        assert rates == sorted(rates)  # cumulative
        firsts = [t["first_success"][p] for t in r["trials"]]
        assert d["final"]["k"] == sum(f is not None and f <= PUSHES for f in firsts)
        assert all(c["n"] == 3 for c in d["curve"])
        lo, hi = d["final"]["ci95"]
        assert lo <= d["final"]["rate"] <= hi
    for t in r["trials"]:
        assert 1 <= t["pushes"] <= PUSHES
        # a larger threshold is never reached before a smaller one
        f = [t["first_success"][p] for p in ("6", "7", "8", "9", "10")]
        reached = [v for v in f if v is not None]
        assert reached == sorted(reached) and f[: len(reached)] == reached


def test_singulation_resume_reuses_logged_trials(singulation_runs):
    from lab.evaluation.policies import PolicySpec
    from lab.evaluation.singulation import evaluate

    log = singulation_runs / "singulation-heuristic.trials.jsonl"
    before = json.loads((singulation_runs / "singulation-heuristic.json").read_text())
    again = evaluate(PolicySpec("heuristic"), trials=3, seed=1, log_path=str(log), resume=True, max_pushes=PUSHES)
    assert again["resumed_trials"] == 3
    assert again["summary"] == before["summary"]


def test_singulation_resume_runs_again_what_another_policy_or_env_logged(singulation_runs, tmp_path):
    from lab.evaluation.policies import PolicySpec
    from lab.evaluation.singulation import evaluate

    logged = (singulation_runs / "singulation-heuristic.trials.jsonl").read_text().splitlines()
    assert logged and all(json.loads(line)["run_key"] for line in logged)
    # the same trials under another env: none reused, the log keeps only the fresh one
    log = tmp_path / "other-env.trials.jsonl"
    log.write_text("\n".join(logged) + "\n")
    other = evaluate(
        PolicySpec("heuristic"),
        trials=1,
        seed=1,
        log_path=str(log),
        resume=True,
        max_pushes=PUSHES,
        sets=("env.push_length=0.08",),
    )
    assert other["resumed_trials"] == 0 and other["summary"]["n"] == 1
    assert [json.loads(line)["run_key"] for line in log.read_text().splitlines()] == [other["run_key"]]
    # a log written before run keys existed is not trusted either
    legacy = tmp_path / "legacy.trials.jsonl"
    legacy.write_text(
        "".join(json.dumps({k: v for k, v in json.loads(line).items() if k != "run_key"}) + "\n" for line in logged)
    )
    again = evaluate(PolicySpec("heuristic"), trials=1, seed=1, log_path=str(legacy), resume=True, max_pushes=PUSHES)
    assert again["resumed_trials"] == 0 and again["run_key"] != other["run_key"]


def test_plot_combines_results(singulation_runs, tmp_path):
    from lab.evaluate import main

    png, md = tmp_path / "bs.png", tmp_path / "bs.md"
    res = [str(singulation_runs / f"singulation-{p}.json") for p in ("random", "heuristic")]
    assert main(["plot", "--results", *res, "--out", str(png), "--table", str(md)]) == 0
    assert png.stat().st_size > 1000
    text = md.read_text()
    assert "| random | 3 |" in text and "| heuristic | 3 |" in text
    # NAME=JSON labels a result (e.g. the same policy name from two checkpoints)
    assert main(["plot", "--results", f"random push={res[0]}", res[1], "--out", str(png), "--table", str(md)]) == 0
    assert "| random push | 3 |" in md.read_text()
    # many rows: the legend goes beside the axes (a wider figure), every row still in the table
    many = [f"row{i}={res[i % 2]}" for i in range(12)]
    assert main(["plot", "--results", *many, "--out", str(png), "--table", str(md)]) == 0
    from PIL import Image

    assert Image.open(png).size[0] > 1.5 * 5 * 120
    assert all(f"| row{i} | 3 |" in md.read_text() for i in range(12))


def test_report_collects_eval_results(singulation_runs, tmp_path):
    import shutil

    from lab.report import main

    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    shutil.copy(singulation_runs / "singulation-random.json", run / "eval")
    (run / "summary.txt").write_text("role what value\nactor-0 transitions 7\n")
    assert main([str(run)]) == 0
    md = (run / "report" / "report.md").read_text()
    assert "| random | 3 |" in md and "actor-0 transitions 7" in md
    assert "98.7" in md and "V-REP" in md  # the paper's Table ablation and the caveat
    assert "<table>" in (run / "report" / "report.html").read_text()
    assert (run / "report" / "singulation-policies.png").is_file()


# ------------------------------------------------------------------ segmentation
@pytest.fixture(scope="module")
def one_scene():
    from lab.evaluation.segmentation import render_scenes

    frames = render_scenes("toy-10", limit=1)
    assert len(frames) == 1 and len(frames[0]["gt"]) >= 2
    return frames


def test_segmentation_gt_as_prediction_is_perfect(one_scene):
    from lab.evaluation.segmentation import score

    gt = one_scene[0]["gt"]
    r = score(one_scene, [(list(gt), [1.0] * len(gt))])
    assert r["ap"] == pytest.approx({"AP50": 1.0, "AP75": 1.0, "AP": 1.0})
    for k in ("overlap", "boundary"):
        assert r[k] == pytest.approx({"precision": 1.0, "recall": 1.0, "f": 1.0})
    assert r["objects"] == len(gt) and r["images"] == 1


def test_segmentation_missing_mask_lowers_recall(one_scene):
    from lab.evaluation.segmentation import score

    gt = one_scene[0]["gt"]
    r = score(one_scene, [(list(gt[1:]), [1.0] * (len(gt) - 1))])
    assert r["overlap"]["precision"] == pytest.approx(1.0)
    assert r["overlap"]["recall"] < 1.0 and r["ap"]["AP50"] < 1.0


def test_components_baseline_finds_objects(one_scene):
    from lab.evaluation.common import env_config
    from lab.evaluation.segmentation import components_predict, score

    f = one_scene[0]
    masks, scores = components_predict(env_config(None))(f["rgb"], f["depth"])
    assert masks and all(s == 1.0 for s in scores)
    r = score(one_scene, [(masks, scores)])
    assert r["overlap"]["precision"] > 0.5


# ------------------------------------------------------------------ show
def test_show_episode_writes_pngs_and_gif(tmp_path):
    from lab.show import main

    assert main(["episode", "--policy", "heuristic", "--max-steps", "2", "--out", str(tmp_path)]) == 0
    pngs = sorted(tmp_path.glob("step-*.png"))
    assert 1 <= len(pngs) <= 2
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)
    assert (tmp_path / "episode.gif").read_bytes()[:3] == b"GIF"


def test_fisher_greater_matches_known_values_and_compare_prints_them(singulation_runs, capsys):
    import math

    from lab.evaluate import main
    from lab.evaluation.stats import fisher_greater

    # all 6 successes in the first of two groups of 200: C(200, 6) / C(400, 6)
    assert abs(fisher_greater(6, 200, 0, 200) - math.comb(200, 6) / math.comb(400, 6)) < 1e-12
    assert abs(fisher_greater(6, 200, 0, 200) - 0.015042) < 1e-5
    assert abs(fisher_greater(4, 200, 0, 200) - 0.061561) < 1e-5
    assert fisher_greater(0, 200, 0, 200) == 1.0 and fisher_greater(0, 10, 5, 10) == 1.0
    res = [str(singulation_runs / f"singulation-{p}.json") for p in ("heuristic", "random")]
    assert main(["compare", f"scripted={res[0]}", res[1]]) == 0
    out = capsys.readouterr().out
    assert "| p | scripted | random |" in out and "| 6 cm |" in out


def test_compare_tests_singulation_rows_on_the_trials_both_ran_only(singulation_runs, tmp_path, capsys):
    """A row of 3 trials against one of its first 2: the test runs on those 2 (re-aggregated), and
    rows with no trial in common (other seeds) are refused."""
    import json

    from lab.evaluate import main

    full = json.loads((singulation_runs / "singulation-heuristic.json").read_text())
    part = dict(full, trials=full["trials"][:2])
    (tmp_path / "part.json").write_text(json.dumps(part))
    assert (
        main(["compare", f"part={tmp_path / 'part.json'}", f"full={singulation_runs / 'singulation-heuristic.json'}"])
        == 0
    )
    out = capsys.readouterr().out
    assert "On the 2 trials both ran (part: 2, full: 3)" in out
    six = [line for line in out.splitlines() if line.startswith("| 6 cm")]
    assert len(six) == 1 and six[0].count("/2 |") == 2
    other = dict(full, trials=[dict(t, seed=t["seed"] + 10**6) for t in full["trials"]])
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="share no trial"):
        main(["compare", str(tmp_path / "other.json"), str(singulation_runs / "singulation-heuristic.json")])


def test_compare_two_grasp_results(tmp_path, capsys):
    import json

    from lab.evaluate import main
    from lab.evaluation.stats import fisher_greater

    for name, k in (("a", 117), ("b", 79)):
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"kind": "grasp", "policy": name, "objects": 6, "summary": {"k": k, "n": 200}})
        )
    assert main(["compare", f"tuned={tmp_path / 'a.json'}", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "| 6 / 6 | 117/200 | 79/200 |" in out
    assert f"{fisher_greater(117, 200, 79, 200):.3f}" in out
    (tmp_path / "s.json").write_text(json.dumps({"kind": "singulation", "policy": "s", "summary": {}}))
    with pytest.raises(SystemExit):  # a grasp result against a singulation result
        main(["compare", str(tmp_path / "a.json"), str(tmp_path / "s.json")])


def test_compare_training_attempt_windows_and_clear_results(tmp_path, capsys):
    import json

    from lab.evaluate import main
    from lab.evaluation.stats import fisher_greater

    for name, k in (("sag", 820), ("vpg", 765)):
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"what": "training-attempts", "window": {"k": k, "n": 1028}, "runs": [name]})
        )
    assert main(["compare", f"sag={tmp_path / 'sag.json'}", f"vpg={tmp_path / 'vpg.json'}"]) == 0
    out = capsys.readouterr().out
    assert "| last attempts | 820/1028 = 79.8 % | 765/1028 = 74.4 % |" in out
    assert f"{fisher_greater(820, 1028, 765, 1028):.3f}" in out
    for name, done, k, trials in (("a", 50, 296, "clear-6"), ("b", 48, 280, "clear-6"), ("c", 49, 290, "clear-10")):
        summary = {"completion": {"k": done, "n": 50}, "grasp_success": {"k": k, "n": 310}}
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"kind": "clear", "policy": name, "trials_file": trials, "summary": summary})
        )
    assert main(["compare", str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "| completion | 50/50 = 100.0 % | 48/50 = 96.0 % |" in out and "| grasp success | 296/310" in out
    with pytest.raises(SystemExit, match="other trials"):
        main(["compare", str(tmp_path / "a.json"), str(tmp_path / "c.json")])
    with pytest.raises(SystemExit, match="training-attempt"):
        main(["compare", str(tmp_path / "a.json"), str(tmp_path / "sag.json")])


# ------------------------------------------------------------------ clearing the table
def test_clear_metrics_follow_vpg():
    from lab.evaluation.clear import aggregate

    def run(start, removed, lost, actions, grasps, ok, reason):
        return {
            "objects_start": start,
            "objects_removed": removed,
            "objects_lost": lost,
            "completed": removed == start,
            "end_reason": reason,
            "actions": actions,
            "pushes": actions - grasps,
            "grasps": grasps,
            "grasp_successes": ok,
        }

    s = aggregate(
        [run(6, 6, 0, 8, 6, 6, "cleared"), run(6, 1, 1, 14, 1, 1, "object-lost"), run(6, 3, 0, 20, 15, 3, "x")]
    )
    assert s["completion"]["k"] == 1 and s["completion"]["n"] == 3
    assert s["grasp_success"]["k"] == 10 and s["grasp_success"]["n"] == 22
    assert s["action_efficiency"] == 6 / 8  # completed runs only
    assert s["action_efficiency_all_runs"] == 10 / 42
    assert s["objects_lost"] == 1 and s["end_reasons"] == {"cleared": 1, "object-lost": 1, "x": 1}


def test_clear_runs_a_real_trial_and_writes_its_table(tmp_path, capsys):
    from lab.evaluate import main

    assert (
        main(
            [
                "clear",
                "--policy",
                "heuristic",
                "--trials",
                "1",
                "--max-actions",
                "4",
                "--set",
                "env.gripper=rg2",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "clear-heuristic-sag-clear-6.json").read_text())
    t = doc["trials"][0]
    assert t["actions"] <= 4 and t["objects_start"] == 6 and doc["gripper"] == "rg2"
    assert t["actions"] == t["pushes"] + t["grasps"] and len(t["primitives"]) == t["actions"]
    assert 0 <= t["pushes_blocked"] <= t["pushes"]
    assert t["completed"] == (t["objects_removed"] == 6)
    assert "completion" in capsys.readouterr().out
    assert main(["clear", "--policy", "heuristic", "--max-failures", "-1"]) == 2
    capsys.readouterr()
    assert main(["clear", "--policy", "heuristic", "--trials", "1", "--set", "env.push_collision_stop=maybe"]) == 2
    assert "env.push_collision_stop: expected bool" in capsys.readouterr().err


# ------------------------------------------------------------------ does Q rank pushes
def test_qrank_aggregate_reads_the_states():
    from lab.evaluation.qrank import LOST_SCORE, aggregate

    st = [
        {
            "rho": 0.5,
            "greedy_percentile": 1.0,
            "greedy_score": 3.0,
            "heuristic_score": 12.0,
            "candidate_scores": [1.0, LOST_SCORE],
            "candidate_q": [0.2, 0.1],
        },
        {
            "rho": -0.1,
            "greedy_percentile": 0.25,
            "greedy_score": LOST_SCORE,
            "heuristic_score": None,
            "candidate_scores": [2.0, 1.0],
            "candidate_q": [0.1, 0.3],
        },
    ]
    s = aggregate([{"states": st}])
    assert s["states"] == 2 and s["rho_mean"] == pytest.approx(0.2) and s["rho_positive"] == 0.5
    assert s["greedy_percentile_mean"] == pytest.approx(0.625)
    assert s["heuristic_beats_greedy"] == 1.0 and s["greedy_loses_object"] == 0.5
    assert s["candidate_loses_object"] == 0.25


def test_qrank_simulates_candidates_of_a_real_checkpoint(tmp_path):
    from lab.evaluate import main

    ckpt = ROOT / "results/stage1/sag.pt"
    assert (
        main(
            [
                "qrank",
                "--policy",
                "sag",
                "--checkpoint",
                str(ckpt),
                "--push-mask",
                "inside",
                "--trials",
                "1",
                "--max-pushes",
                "2",
                "--push-candidates",
                "4",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "qrank-sag.json").read_text())
    states = doc["trials"][0]["states"]
    assert 1 <= len(states) <= 2 and all(s["candidates"] == 4 == len(s["candidate_scores"]) for s in states)
    assert doc["summary"]["states"] == len(states)
    assert main(["qrank", "--policy", "heuristic"]) == 2


def test_clear_vpg_mode_lets_the_policy_pick_push_or_grasp(tmp_path):
    from lab.evaluate import main

    argv = ["clear", "--policy", "random", "--mode", "vpg", "--trials", "1", "--max-actions", "8"]
    assert main([*argv, "--set", "env.gripper=rg2", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "clear-random-vpg-clear-6.json").read_text())
    t = doc["trials"][0]
    assert doc["mode"] == "vpg" and doc["stage"] == 3
    assert t["pushes"] > 0 and t["grasps"] > 0  # a push or a grasp with probability 1/2 each


def test_network_policy_takes_the_primitive_of_the_higher_q():
    import numpy as np

    from actors.policy import NetworkPolicy

    pol = NetworkPolicy(net=None, device="cpu")
    push, grasp = np.zeros((4, 8, 8), np.float32), np.zeros((4, 8, 8), np.float32)
    push[1, 2, 3], grasp[2, 5, 6] = 0.9, 0.4
    none = np.zeros((8, 8), bool)
    a = pol.choose(push, grasp, "any", none, "none")
    assert (a.primitive, a.rotation, a.row, a.col) == ("push", 1, 2, 3) and pol.last_q[1, 2, 3] == np.float32(0.9)
    grasp[0, 1, 1] = 1.5
    a = pol.choose(push, grasp, "any", none, "none")
    assert (a.primitive, a.rotation, a.row, a.col) == ("grasp", 0, 1, 1)
    movable = np.zeros((4, 8, 8), bool)
    movable[0, 0, 0] = True  # the allowed pushes: the best push is now worth 0 < 1.5 anyway
    assert pol.choose(push, grasp, "any", none, "none", movable).primitive == "grasp"


def test_the_committed_clear_trials_are_accepted_and_a_missing_file_is_named():
    """`sag eval clear --trials-file` takes the committed trial files (data without a .sha256
    sidecar, like every file of actors/testcases/) and refuses a missing one in one line."""
    from pathlib import Path

    from lab.evaluate import trials_file_problem

    root = Path(__file__).resolve().parents[1] / "actors" / "testcases"
    assert trials_file_problem(str(root / "clear-6.jsonl")) == ""
    assert trials_file_problem(str(root / "clear-10.jsonl")) == ""
    assert trials_file_problem("") == ""
    assert trials_file_problem(str(root / "nope.jsonl")).endswith("nope.jsonl: no such file")


def test_a_grasp_checkpoint_chooses_the_grasps_and_the_push_checkpoint_the_pushes(tmp_path):
    """--grasp-checkpoint (VPG's separate networks): grasps from the second checkpoint's GraspNet,
    pushes from the first's PushNet; checkpoints that read other state channels are refused."""
    import dataclasses

    import numpy as np

    from actors.policy import NetworkPolicy
    from actors.sim.env import SagEnv
    from lab.evaluate import main
    from lab.evaluation.common import env_config
    from lab.evaluation.policies import PolicySpec, build, load_network
    from sag.types import GRASP, PUSH, Stage

    push_pt, grasp_pt = ROOT / "results/stage1/sag.pt", ROOT / "results/stage2/sag-stage2.pt"
    cfg = env_config(None)
    pair = build(PolicySpec("sag", str(push_pt), push_mask="inside", grasp_checkpoint=str(grasp_pt)), cfg)
    env = SagEnv(cfg, seed=5)
    try:
        obs = env.reset(Stage.COORDINATION)
        x = obs.state.as_network_input()
        push_q, pushed_grasp_q = NetworkPolicy(load_network(str(push_pt))[0], "cpu").q_maps(x)
        grasp_q = NetworkPolicy(load_network(str(grasp_pt))[0], "cpu").q_maps(x)[1]
        assert not np.allclose(grasp_q, pushed_grasp_q)  # the two GraspNets differ: the test can tell them apart
        acted = pair.act(dataclasses.replace(obs, primitive=GRASP), np.random.default_rng(0))
        assert acted.action.primitive == GRASP and np.allclose(acted.grasp_q, grasp_q)
        acted = pair.act(dataclasses.replace(obs, primitive=PUSH), np.random.default_rng(0))
        assert acted.action.primitive == PUSH and np.allclose(acted.push_q, push_q)
    finally:
        env.close()
    no_h = ROOT / "results/grasp/downstream/vpg/vpg.pt"  # trained without h_t
    with pytest.raises(ValueError, match="same state"):
        build(PolicySpec("sag", str(push_pt), grasp_checkpoint=str(no_h)), cfg)
    argv = ["clear", "--policy", "sag", "--checkpoint", str(push_pt), "--grasp-checkpoint", str(no_h), "--trials", "1"]
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--out", str(tmp_path)])
    assert exit_.value.code == 2
    with pytest.raises(ValueError, match="sag policy"):
        PolicySpec("heuristic", grasp_checkpoint=str(grasp_pt))


def test_a_push_ensemble_averages_the_push_q_maps_of_its_checkpoints(tmp_path):
    """--ensemble: the greedy push reads the mean of the PushNet Q-maps of --checkpoint and the
    other runs' checkpoints; the grasp map stays --checkpoint's; checkpoints that read other
    state channels, a repeated checkpoint and a scripted policy are refused."""
    import dataclasses

    import numpy as np

    from actors.policy import NetworkPolicy
    from actors.sim.env import SagEnv
    from lab.evaluate import main
    from lab.evaluation.common import env_config
    from lab.evaluation.policies import PolicySpec, build, load_network
    from lab.evaluation.singulation import run_key
    from sag.types import PUSH, Stage

    a, b = ROOT / "results/stage1/sag.pt", ROOT / "results/stage1/experiments/seed1/seed1.pt"
    cfg = env_config(None)
    spec = PolicySpec("sag", str(a), push_mask="inside", push_ensemble=(str(b),))
    pair = build(spec, cfg)
    env = SagEnv(cfg, seed=5)
    try:
        obs = dataclasses.replace(env.reset(Stage.SINGULATION), primitive=PUSH)
        x = obs.state.as_network_input()
        qa, ga = NetworkPolicy(load_network(str(a))[0], "cpu").q_maps(x)
        qb = NetworkPolicy(load_network(str(b))[0], "cpu").q_maps(x)[0]
        assert not np.allclose(qa, qb)  # two runs: the mean differs from either
        acted = pair.act(obs, np.random.default_rng(0))
        assert np.allclose(acted.push_q, (qa + qb) / 2, atol=1e-6) and np.allclose(acted.grasp_q, ga)
    finally:
        env.close()
    alone = PolicySpec("sag", str(a), push_mask="inside").to_dict()
    assert run_key(spec.to_dict(), {}, 8) != run_key(alone, {}, 8)
    alone.pop("push_ensemble")  # a trial logged before the field existed keeps its key
    assert run_key(alone, {}, 8) == run_key(PolicySpec("sag", str(a), push_mask="inside").to_dict(), {}, 8)
    no_h = ROOT / "results/grasp/downstream/vpg/vpg.pt"  # trained without h_t
    with pytest.raises(ValueError, match="same state"):
        build(PolicySpec("sag", str(a), push_ensemble=(str(no_h),)), cfg)
    argv = ["singulation", "--policy", "sag", "--checkpoint", str(a), "--ensemble", str(no_h), "--trials", "1"]
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--out", str(tmp_path)])
    assert exit_.value.code == 2
    for bad in ((str(a),), (str(b), str(b))):
        with pytest.raises(ValueError, match="each checkpoint once"):
            PolicySpec("sag", str(a), push_ensemble=bad)
    with pytest.raises(ValueError, match="sag policy"):
        PolicySpec("heuristic", push_ensemble=(str(b),))
