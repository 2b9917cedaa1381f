"""Where ``sag eval curve`` places each checkpoint: transitions and wall time, over resumed runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _run(folder: Path, rows: list[tuple[float, str, str, str, float]], steps: list[int], log: str = "") -> Path:
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "logs").mkdir()
    (folder / "logs" / "learner.log").write_text(log)
    for s in steps:
        (folder / "checkpoints" / f"ckpt-{s:010d}.pt").write_bytes(b"")
    (folder / "history.jsonl").write_text(
        "".join(
            json.dumps({"t": t, "proc": proc, "role": role, "values": {metric: v}}) + "\n"
            for t, proc, role, metric, v in rows
        )
        + '{"t": 1'
    )  # and a line cut by a kill
    return folder


def test_checkpoints_are_placed_by_the_history_of_their_run_and_summed_over_runs(tmp_path):
    from lab.curve import plan

    steps, trans = "sag_learner_steps_total", "sag_actor_transitions_total"
    a, b = "actor-0", "actor-1"
    first = _run(
        tmp_path / "a",
        [
            (10, "learner", "learner", steps, 0),
            (10, a, "actor", trans, 5),
            (10, b, "actor", trans, 5),
            (20, "learner", "learner", steps, 100),
            (20, a, "actor", trans, 40),
            (20, b, "actor", trans, 60),
            # actor-1 restarted: its counter begins again, the 60 it published stay counted
            (30, "learner", "learner", steps, 200),
            (30, a, "actor", trans, 80),
            (30, b, "actor", trans, 20),
        ],
        [100, 200],
    )
    second = _run(
        tmp_path / "b",
        [
            (5, "learner", "learner", steps, 0),
            (5, "actor-0", "actor", trans, 10),
            (15, "learner", "learner", steps, 50),
            (15, "actor-0", "actor", trans, 30),
        ],
        [250, 260],
        log="INFO sag.learner: resumed from results/a/ckpt-0000000200.pt at step 200\n",
    )
    pts = plan([str(first), str(second)], every=1)
    assert [p["step"] for p in pts] == [100, 200, 250, 260]
    assert [p["transitions"] for p in pts] == [100, 160, 190, 190]
    assert [p["wall_s"] for p in pts] == [20.0, 30.0, 45.0, 45.0]  # 260: after the last row, at its end
    assert [p["step"] for p in plan([str(first), str(second)], every=3)] == [100, 260]  # the last always


def test_a_run_without_checkpoints_is_refused(tmp_path):
    from lab.curve import plan

    run = _run(tmp_path / "a", [(1, "learner", "learner", "sag_learner_steps_total", 0)], [])
    with pytest.raises(SystemExit, match="no checkpoints"):
        plan([str(run)], 1)


def test_the_table_and_the_plot_show_every_point_with_its_interval(tmp_path):
    from lab.curve import plot, table
    from lab.evaluation.stats import rate

    points = [
        {"step": s, "transitions": 2 * s, "wall_s": 3.0 * s, "success": {"6": rate(k, 50), "10": rate(k // 2, 50)}}
        for s, k in ((250, 5), (500, 20))
    ]
    md = table(points)
    assert "| 500 | 1000 | 25.0 | 20/50 = 40 % [" in md and md.count("\n") == 4
    ref = {"summary": {"thresholds": {"6": {"final": rate(45, 50)}, "10": {"final": rate(40, 50)}}}}
    plot(points, tmp_path / "curve.png", "t", {"heuristic": ref})
    assert (tmp_path / "curve.png").stat().st_size > 10_000


def test_the_checkpoint_rule_takes_the_best_mean_over_p_of_the_last_few(tmp_path):
    """--last N --select: the last N checkpoints only, the highest mean over 6-10 cm (not the
    6 cm rate alone), the later one on a tie; copied with its sha256, selected.json says why."""
    import hashlib

    from lab.curve import plan, select_best, write_selected
    from lab.evaluation.stats import rate

    run = _run(tmp_path / "a", [(1, "learner", "learner", "sag_learner_steps_total", 0)], [250, 500, 750, 1000])
    assert [p["step"] for p in plan([str(run)], 1, last=2)] == [750, 1000]
    assert [p["step"] for p in plan([str(run)], 1, last=9)] == [250, 500, 750, 1000]

    def point(step: int, ks: list[int]) -> dict:
        ckpt = run / "checkpoints" / f"ckpt-{step:010d}.pt"
        ckpt.write_bytes(f"weights of {step}".encode())
        return {
            "step": step,
            "checkpoint": str(ckpt),
            "success_all": {p: rate(k, 50) for p, k in zip(("6", "7", "8", "9", "10"), ks)},
        }

    high6 = point(500, [40, 10, 5, 2, 0])  # best at 6 cm, mean 11.4 / 50
    even = point(750, [30, 20, 15, 10, 5])  # mean 16 / 50
    tie = point(1000, [30, 20, 15, 5, 10])  # the same mean, later
    assert select_best([high6, even]) is even
    assert select_best([high6, even, tie]) is tie
    doc = write_selected([high6, even, tie], tmp_path, str(tmp_path / "out" / "x.pt"), "dev.jsonl")
    data = (tmp_path / "out" / "x.pt").read_bytes()
    assert data == b"weights of 1000"
    assert (tmp_path / "out" / "x.pt.sha256").read_text().strip() == hashlib.sha256(data).hexdigest()
    assert json.loads((tmp_path / "selected.json").read_text())["selected"]["step"] == 1000 == doc["selected"]["step"]
    with pytest.raises(ValueError):
        select_best([])
