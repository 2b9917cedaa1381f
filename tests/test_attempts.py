"""`sag eval attempts`: grasp success over a training run's last N attempts, from its history."""

from __future__ import annotations

import json

import pytest

from lab.evaluate import main as eval_main
from lab.evaluation.attempts import evaluate, table, window


def _write(run, rows):
    run.mkdir(parents=True, exist_ok=True)
    (run / "history.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def _rec(t, proc, attempts, successes):
    return {
        "t": t,
        "proc": proc,
        "role": "actor",
        "values": {"sag_actor_grasp_attempts_total": attempts, "sag_actor_grasp_success_total": successes},
    }


def test_the_window_holds_the_last_attempts_exactly(tmp_path):
    # two actors, 50 attempts each per 30 s; actor-0 succeeds 1 in 5 until 300 s, then 4 in 5
    rows = []
    for i in range(1, 21):
        t = 30.0 * i
        s0 = 10 * min(i, 10) + 40 * max(0, i - 10)
        rows += [_rec(t, "actor-0", 50 * i, s0), _rec(t, "actor-1", 50 * i, 25 * i)]
    _write(tmp_path / "r", rows)
    res = evaluate([str(tmp_path / "r")], 1000)
    w = res["window"]
    assert res["attempts"] == 2000 and w["n"] == 1000  # 100 attempts per recording: exact
    assert w["k"] == 400 + 250  # the last 10 recordings: actor-0 40 / 50, actor-1 25 / 50 each
    assert w["rate"] == pytest.approx(0.65)
    assert w["ci95"][0] < 0.65 < w["ci95"][1]
    assert w["attempts_before"] == 1000
    # the curve moves with the change in skill
    assert res["curve"][0]["rate"] < res["curve"][-1]["rate"]


def test_a_restarted_actor_keeps_counting_and_resumed_runs_add_up(tmp_path):
    a = [_rec(30.0, "actor-0", 300, 30), _rec(60.0, "actor-0", 600, 60), _rec(90.0, "actor-0", 100, 50)]
    _write(tmp_path / "a", a)  # restarted between 60 and 90 s: 700 attempts, 110 successes
    _write(tmp_path / "b", [_rec(30.0, "actor-0", 400, 400)])  # the resumed run
    res = evaluate([str(tmp_path / "a"), str(tmp_path / "b")], 500)
    assert res["attempts"] == 1100 and res["successes"] == 510
    assert res["window"]["n"] == 500 and res["window"]["k"] == 450  # from run a's 60 s recording on


def test_too_few_attempts_give_no_window_and_no_history_is_an_error(tmp_path, capsys):
    assert window([(30.0, 10.0, 5.0)], 1000) is None
    _write(tmp_path / "r", [_rec(30.0, "actor-0", 10, 5)])
    assert eval_main(["attempts", "--run", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 0
    assert "fewer than 1000" in (tmp_path / "o" / "attempts.md").read_text()
    assert eval_main(["attempts", "--run", str(tmp_path / "missing")]) == 2
    assert "no history" in capsys.readouterr().err
    _write(tmp_path / "push", [{"t": 1.0, "proc": "actor-0", "role": "actor", "values": {}}])
    assert eval_main(["attempts", "--run", str(tmp_path / "push")]) == 2


def test_reference_rows_are_drawn_beside_the_run_and_bad_ones_refused(tmp_path, capsys):
    for name, rate in (("a", 1), ("b", 3)):
        _write(tmp_path / name, [_rec(30.0 * i, "actor-0", 100 * i, 25 * rate * i) for i in range(1, 16)])
    assert eval_main(["attempts", "--run", str(tmp_path / "b"), "--out", str(tmp_path / "ob")]) == 0
    ref = tmp_path / "ob" / "attempts.json"
    args = ["attempts", "--run", str(tmp_path / "a"), "--name", "a", "--out", str(tmp_path / "oa")]
    assert eval_main(args + ["--reference", f"b={ref}"]) == 0
    assert (tmp_path / "oa" / "attempts.png").stat().st_size > 0
    capsys.readouterr()
    assert eval_main(args + ["--reference", str(ref)]) == 2  # no NAME=
    assert "NAME=JSON" in capsys.readouterr().err
    (tmp_path / "other.json").write_text(json.dumps({"kind": "clear"}))
    assert eval_main(args + ["--reference", f"x={tmp_path / 'other.json'}"]) == 2
    assert "not a sag eval attempts result" in capsys.readouterr().err
    assert eval_main(args + ["--reference", f"x={tmp_path / 'nothing.json'}"]) == 2


def test_the_first_window_counts_from_the_start_and_not_for_a_resumed_run(tmp_path, capsys):
    # 120 attempts per 30 s; 30 % succeed in the first 600 s, 90 % after
    rows = [_rec(30.0 * i, "actor-0", 120 * i, 36 * min(i, 20) + 108 * max(0, i - 20)) for i in range(1, 31)]
    _write(tmp_path / "r", rows)
    res = evaluate([str(tmp_path / "r")], 1000, first=1000)
    f = res["first"]
    assert (f["attempts_before"], f["n"], f["k"]) == (0, 1080, 36 * 9)  # recordings 1-9, from 0
    assert f["rate"] == pytest.approx(0.3) and res["window"]["rate"] == pytest.approx(0.9, abs=0.01)
    assert "the first 1000 | 1-1080 (n = 1080) | 324 | 30.0 %" in table(res)
    # the same history, but the run started from a checkpoint: no from-scratch figure
    (tmp_path / "r" / "config.yaml").write_text("learner:\n  init_from: runs/x/ckpt.pt\n")
    res = evaluate([str(tmp_path / "r")], 1000, first=1000)
    assert res["first"] is None and res["init_from"] == "runs/x/ckpt.pt"
    assert eval_main(["attempts", "--run", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 0
    assert "started from runs/x/ckpt.pt" in (tmp_path / "o" / "attempts.md").read_text()
    # two from-scratch runs compare on both windows
    (tmp_path / "r" / "config.yaml").unlink()
    _write(tmp_path / "s", [_rec(30.0 * i, "actor-0", 120 * i, 60 * i) for i in range(1, 31)])
    for name in "rs":
        assert eval_main(["attempts", "--run", str(tmp_path / name), "--out", str(tmp_path / f"o{name}")]) == 0
    capsys.readouterr()
    a, b = (f"{name}={tmp_path / f'o{name}' / 'attempts.json'}" for name in "rs")
    assert eval_main(["compare", a, b]) == 0
    out = capsys.readouterr().out
    assert "| first attempts | 324/1080 = 30.0 % | 540/1080 = 50.0 %" in out and "| last attempts |" in out


def test_rows_of_runs_pool_and_test_by_run_and_by_attempt(tmp_path, capsys):
    from lab.evaluation.runs import permutation_greater

    assert permutation_greater([3, 4, 5], [0, 1, 2]) == pytest.approx(1 / 20)  # the extreme split of C(6, 3)
    assert permutation_greater([0, 1, 2], [3, 4, 5]) == 1.0
    paths = {}
    for name, per in (("a1", 20), ("a2", 30), ("b1", 60), ("b2", 70)):  # successes per 100 attempts
        _write(tmp_path / name, [_rec(30.0 * i, "actor-0", 100 * i, per * i) for i in range(1, 13)])
        assert eval_main(["attempts", "--run", str(tmp_path / name), "--out", str(tmp_path / f"o{name}")]) == 0
        paths[name] = str(tmp_path / f"o{name}" / "attempts.json")
    capsys.readouterr()
    args = ["runs", "--row", f"a={paths['a1']},{paths['a2']}", "--row", f"b={paths['b1']},{paths['b2']}"]
    assert eval_main(args + ["--against", "a", "--out", str(tmp_path / "t.md")]) == 0
    out = capsys.readouterr().out
    # 1,000 attempts each from scratch: a 200 + 300 of 2,000, b 600 + 700
    assert "| a | 2 | 20.0 %, 30.0 % | 25.0 % | 500/2000 = 25.0 %" in out
    assert "| b | 2 | 60.0 %, 70.0 % | 65.0 % | 1300/2000 = 65.0 %" in out
    res = json.loads((tmp_path / "t.json").read_text())["rows"]["b"]["against"]
    assert res["fisher_greater"] < 1e-12 and res["permutation_greater"] == pytest.approx(1 / 6)  # 2 runs: C(4, 2)
    assert res["fisher_less"] == pytest.approx(1.0) and res["permutation_less"] == 1.0
    # the plot reads each run's history beside its attempts.json
    assert eval_main(args + ["--plot", str(tmp_path / "runs.png")]) == 2
    assert "no run has its history.jsonl" in capsys.readouterr().err
    (tmp_path / "oa1" / "history.jsonl").write_text((tmp_path / "a1" / "history.jsonl").read_text())
    assert eval_main(args + ["--plot", str(tmp_path / "runs.png")]) == 0
    assert (tmp_path / "runs.png").stat().st_size > 0
    # refused: no NAME=, a result of another kind, a run without the window, an unknown --against
    (tmp_path / "other.json").write_text(json.dumps([1, 2]))
    _write(tmp_path / "r", [_rec(30.0, "actor-0", 10, 5)])
    assert eval_main(["attempts", "--run", str(tmp_path / "r"), "--out", str(tmp_path / "or")]) == 0
    for bad, msg in (
        (["--row", paths["a1"]], "NAME=JSON"),
        (["--row", f"x={tmp_path / 'other.json'}"], "not a sag eval attempts result"),
        (["--row", f"x={tmp_path / 'or' / 'attempts.json'}"], "no 'first' window"),
        (["--row", f"x={paths['a1']}", "--against", "y"], "not one of the rows"),
        (["--row", f"x={paths['a1']}", "--row", f"x={paths['a2']}"], "names repeat"),
    ):
        capsys.readouterr()
        assert eval_main(["runs", *bad]) == 2
        assert msg in capsys.readouterr().err


def test_rows_of_clear_results_compare_by_completion_and_grasp_success(tmp_path, capsys):
    def clear(name, done, grasps_ok, grasps):
        path = tmp_path / f"{name}.json"
        summary = {"completion": {"k": done, "n": 50, "rate": done / 50}, "grasp_success": {}}
        summary["grasp_success"] = {"k": grasps_ok, "n": grasps, "rate": grasps_ok / grasps}
        path.write_text(json.dumps({"kind": "clear", "summary": summary}))
        return str(path)

    a = f"a={clear('a1', 40, 200, 300)},{clear('a2', 42, 210, 300)}"
    b = f"b={clear('b1', 50, 290, 300)},{clear('b2', 49, 280, 300)}"
    assert eval_main(["runs", "--row", a, "--row", b, "--window", "completion", "--against", "a"]) == 0
    out = capsys.readouterr().out
    assert "Completion of each run's checkpoint" in out and "| b | 2 | 100.0 %, 98.0 % | 99.0 % | 99/100" in out
    assert eval_main(["runs", "--row", a, "--window", "grasp_success"]) == 0
    assert "410/600" in capsys.readouterr().out
    attempts = tmp_path / "att.json"
    attempts.write_text(json.dumps({"what": "training-attempts", "first": None}))
    assert eval_main(["runs", "--row", f"x={attempts}", "--window", "completion"]) == 2
    assert "not a sag eval clear result" in capsys.readouterr().err
