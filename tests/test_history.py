"""The metric history of a run (sag/history.py): counters across restarts, rates, the plot."""

from __future__ import annotations

import json

from sag.history import load, plot, rate_per, row, series


def _rows():
    rows = []
    # two actors; actor-1 restarts after t=60 (its counter begins again at 0)
    for t, a0, a1 in [(0, 0, 0), (30, 10, 12), (60, 20, 25), (90, 30, 3), (120, 40, 13)]:
        rows.append(
            row(
                "actor-0",
                "actor",
                {"sag_actor_transitions_total": a0, 'sag_actor_reward_total{primitive="push"}': a0 / 2},
                t,
            )
        )
        rows.append(
            row(
                "actor-1",
                "actor",
                {"sag_actor_transitions_total": a1, 'sag_actor_reward_total{primitive="push"}': a1 / 2},
                t,
            )
        )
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
    t, v = rate_per(
        series(rows, "actor", "sag_actor_reward_total"), series(rows, "actor", "sag_actor_transitions_total"), window=60
    )
    assert t[0] == 30 and all(abs(x - 0.5) < 1e-9 for x in v)


def test_plot_writes_a_png_and_load_skips_a_cut_line(tmp_path):
    path = tmp_path / "history.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in _rows()) + '{"t": 150, "pro')
    assert len(load(path)) == 15
    out = plot(tmp_path)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_soak_rss_growth_is_a_slope_after_the_warm_up():
    from lab.soak import SoakResult, growth_percent_per_h, rss_growth

    # pid 7: 500 MB flat for 10 min after a start-up jump; pid 8 (a restart) lives 2 min
    rows = [(float(t), 7, (300 if t < 60 else 500) * 1024 + (t % 2) * 64) for t in range(0, 600, 10)]
    rows += [(float(t), 8, 800 * 1024 + (t - 600) * 1024) for t in range(600, 720, 10)]
    growth, last = rss_growth({"learner": rows})
    assert abs(growth["learner"]) < 30  # flat apart from +-64 KB noise; the start-up jump is left out
    assert last["learner"] == (800 * 1024 + 110 * 1024) / 1024
    res = SoakResult(duration_s=720, rss_mb_per_h={"learner": 9.1}, rss_last_mb={"learner": 910.0})
    assert abs(growth_percent_per_h(res)["learner"] - 1.0) < 1e-9
    growing = [(float(t), 9, 100 * 1024 + t * 10) for t in range(0, 3600, 60)]  # 10 KB/s = 35 MB/h
    g, _ = rss_growth({"actor": growing})
    assert abs(g["actor"] - 36000 * 10 / 1024 / 10) < 0.5


def test_memory_growth_per_process_takes_the_longest_life_and_shows_a_plateau():
    from sag.history import memory, memory_table

    rows = []
    for t in range(0, 3600, 30):
        # replay: +100 MB/h for the whole hour; learner: grows in the first half hour, then flat
        rows.append(
            row(
                "replay",
                "replay",
                {"process_resident_memory_bytes": (200 + 100 * t / 3600) * 2**20, "process_start_time_seconds": 1000.0},
                t,
            )
        )
        lmb = 500 + min(t, 1800) * 100 / 1800
        rows.append(
            row(
                "learner",
                "learner",
                {
                    "process_resident_memory_bytes": lmb * 2**20,
                    "process_start_time_seconds": 1000.0 if t < 600 else 1700.0,
                },
                t,
            )
        )
    mem = memory(rows, warmup_s=0.0)
    assert abs(mem["replay"]["mb_per_h"] - 100.0) < 1.0
    assert abs(mem["replay"]["late_mb_per_h"] - 100.0) < 1.0
    assert abs(mem["replay"]["peak_mb_per_h"] - 100.0) < 3.0
    assert mem["learner"]["restarts"] == 1.0  # two lives; the longer (from t = 600 s) is measured
    assert abs(mem["learner"]["late_mb_per_h"]) < 1.0 < mem["learner"]["mb_per_h"]
    assert "| replay |" in memory_table(mem)


def test_every_role_serves_its_resident_memory():
    from sag.metrics import Metrics

    from prometheus_client import generate_latest

    text = generate_latest(Metrics("router").registry).decode()
    rss = [ln for ln in text.splitlines() if ln.startswith("process_resident_memory_bytes ")]
    assert rss and float(rss[0].split()[1]) > 10 * 2**20


def test_soak_profile_separates_a_plateau_from_growth_and_the_table_prints_it():
    from lab.soak import Kill, SoakResult, growth_profile, table

    plateau = [(float(t), 1, int((400 + min(t, 600) / 6) * 1024)) for t in range(0, 1800, 10)]
    prof = growth_profile(plateau, warmup_s=60.0)
    assert prof["late_mb_per_h"] is not None and abs(prof["late_mb_per_h"]) < 1.0 < prof["mb_per_h"]
    assert abs(prof["peak_mb"] - 500.0) < 0.1 and prof["lives"] == 1.0
    assert abs(prof["peak_mb_per_h"]) < 1e-6  # the second half's peak is the first half's
    res = SoakResult(
        duration_s=1800,
        kills=[Kill("replay", 5, 120.0, 3.0)],
        rss_mb_per_h={"replay": prof["mb_per_h"]},
        rss_last_mb={"replay": 500.0},
        rss_profile={"replay": prof},
        warmup_s=60.0,
    )
    text = table(res)
    row = [ln for ln in text.splitlines() if ln.startswith("replay ")][-1]  # the RSS table's
    assert "after its first 60 s" in text and row.split()[-2:] == ["+0.0", f"{prof['measured_s'] / 60:.1f}"]


def test_soak_frame_accounting_counts_dead_letters_apart_from_losses(redis_server, tmp_path):
    """On a real redis-server: a labelled entry is acknowledged, a dead-lettered one is neither
    acknowledged nor lost, an unread one is still in Redis; lost = pushed - all three."""
    import json

    import redis

    from lab.soak import SoakResult, frame_accounting
    from sag.store import FrameStream

    stream = FrameStream(redis_server.config(), "acct")
    stream.ensure_group()
    ids = [stream.push(f"f{i}", b"x" * 10) for i in range(4)]
    got = stream.read("c0", count=3)
    assert [e.entry_id for e in got] == ids[:3]
    stream.ack([got[0].entry_id])  # labelled ...
    (tmp_path / "labels" / "c0").mkdir(parents=True)
    (tmp_path / "labels" / "c0" / "manifest.jsonl").write_text(json.dumps({"entry": got[0].entry_id}) + "\n")
    stream.dead_letter(got[1], "image shapes differ")  # failed twice
    stream.ack([got[2].entry_id])  # acknowledged without a label: lost
    r = redis.Redis(host="127.0.0.1", port=redis_server.port, password=redis_server.password)
    pushed, acked, dead, in_redis = frame_accounting(r, stream.key, tmp_path)
    assert (pushed, acked, dead, in_redis) == (4, 1, 1, 1)
    res = SoakResult(duration_s=1, pushed=pushed, acked=acked, dead_lettered=dead, in_redis=in_redis)
    assert res.frames_lost == 1


def test_soak_flow_and_bar_logic():
    """Which counter shows data moving through a killed role, and the bar's three parts."""
    from lab.soak import Kill, SoakResult, flow_value, table

    samples = {
        "actor-0": {'sag_actor_transitions_total{primitive="push"}': 5.0, "sag_actor_frame_pairs_total": 2.0},
        "actor-1": {'sag_actor_transitions_total{primitive="push"}': 7.0, "sag_actor_frame_pairs_total": 3.0},
        "replay": {'sag_replay_inserts_total{table="push"}': 11.0},
    }
    assert flow_value("actor-1", samples) == 7.0  # its own new process
    assert flow_value("router", samples) == 11.0  # transitions reaching replay
    assert flow_value("redis", samples) == 5.0  # frame pairs from every actor
    assert flow_value("learner", samples) is None  # no learner answered
    res = SoakResult(
        duration_s=60,
        kills=[Kill("redis", 9, 10.0, 2.0, moves_after_s=4.0), Kill("router", 8, 40.0, 3.0)],
        rss_mb_per_h={"replay": 1.0},
        rss_last_mb={"replay": 100.0},
        up_rc=0,
    )
    assert res.meets_bar
    text = table(res)
    assert "4.0" in text and "bar (every role back, 0 lost, memory < 5 %/h): met" in text
    assert not SoakResult(duration_s=1, up_rc=0, replay_lost=1).meets_bar
    assert not SoakResult(duration_s=1, up_rc=0, rss_mb_per_h={"x": 6.0}, rss_last_mb={"x": 100.0}).meets_bar
    assert not SoakResult(duration_s=1, up_rc=0, kills=[Kill("replay", 1, 1.0)]).meets_bar


def test_soak_memory_bar_reads_only_lives_long_enough_to_measure():
    """A role whose longest life is minutes (killed often) is shown and marked, not read by the
    memory bar; a long life that grows fails it; with no long life the memory part is not met."""
    from lab.soak import SoakResult, memory_held, table

    short = {"measured_s": 300.0, "peak_mb": 13.0}
    long = {"measured_s": 1500.0, "peak_mb": 100.0}
    res = SoakResult(
        duration_s=1800,
        up_rc=0,
        rss_mb_per_h={"redis": 4.0, "replay": 1.0},  # redis +31 %/h over 5 min; replay +1 %/h
        rss_last_mb={"redis": 13.0, "replay": 100.0},
        rss_profile={"redis": short, "replay": long},
    )
    held, not_read = memory_held(res)
    assert set(held) == {"replay"} and not_read == {"redis": 300.0}
    assert res.meets_bar
    text = table(res)
    assert "5.0*" in text and "measured for under 15 min" in text and ": met" in text
    res.rss_mb_per_h["replay"] = 6.0
    assert not res.meets_bar  # a long life growing 6 %/h
    res.rss_mb_per_h["replay"] = 1.0
    res.rss_profile["replay"] = {"measured_s": 600.0}
    assert not res.meets_bar  # no role measured 15 min: memory not measured
    assert "no role lived 15 min" in table(res)
    res.min_life_s = 0.0
    assert res.meets_bar is False  # redis's 31 %/h is read now
