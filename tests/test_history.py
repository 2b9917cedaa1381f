"""The metric history of a run (sag/history.py): counters across restarts, rates, the plot."""
from __future__ import annotations

import json

from sag.history import load, plot, rate_per, row, series


def _rows():
    rows = []
    # two actors; actor-1 restarts after t=60 (its counter begins again at 0)
    for t, a0, a1 in [(0, 0, 0), (30, 10, 12), (60, 20, 25), (90, 30, 3), (120, 40, 13)]:
        rows.append(row("actor-0", "actor", {"sag_actor_transitions_total": a0,
                                              'sag_actor_reward_total{primitive="push"}': a0 / 2}, t))
        rows.append(row("actor-1", "actor", {"sag_actor_transitions_total": a1,
                                              'sag_actor_reward_total{primitive="push"}': a1 / 2}, t))
        rows.append(row("learner", "learner", {"sag_learner_loss": 1.0 / (1 + t)}, t))
    return rows


def test_series_sums_processes_and_keeps_counters_monotone_across_restarts():
    t, v = series(_rows(), "actor", "sag_actor_transitions_total")
    assert t == [0, 30, 60, 90, 120]
    # actor-1 after its restart: 25 + 3 and 25 + 13
    assert v == [0, 22, 45, 30 + 28, 40 + 38]


def test_gauges_are_averaged_not_summed():
    t, v = series(_rows(), "learner", "sag_learner_loss")
    assert v[0] == 1.0 and abs(v[-1] - 1 / 121) < 1e-12


def test_rate_per_gives_reward_per_action_over_a_window():
    rows = _rows()
    t, v = rate_per(series(rows, "actor", "sag_actor_reward_total"),
                    series(rows, "actor", "sag_actor_transitions_total"), window=60)
    assert t[0] == 30 and all(abs(x - 0.5) < 1e-9 for x in v)


def test_plot_writes_a_png_and_load_skips_a_cut_line(tmp_path):
    path = tmp_path / "history.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in _rows()) + '{"t": 150, "pro')
    assert len(load(path)) == 15
    out = plot(tmp_path)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
