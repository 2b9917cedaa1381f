"""A run's metric history without Prometheus: ``runs/<id>/history.jsonl`` and its plot.

``sag up`` appends one JSON line per role process every ``history_every_s`` seconds (the
values of :data:`HISTORY_METRICS`, summed over labels), so a finished run keeps its
training curve.  ``sag history record runs/<id>`` does the same from outside for a run
that is already going; ``sag history plot runs/<id>`` draws ``history.png``;
``sag history memory runs/<id>`` gives each process's resident-memory growth (MB and per
cent per hour, after a warm-up, over the whole run and over its second half, where a
plateau shows).

Usage::

    sag history plot runs/stage1-cpu            # -> runs/stage1-cpu/history.png
    sag history record runs/stage1-cpu --every 30
    sag history memory runs/stage1-cpu --warmup 600 --json memory.json
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path
from typing import Iterable, Sequence

from sag.metrics import scrape, total

#: role -> metrics recorded (sums over their label sets)
HISTORY_METRICS: dict[str, tuple[str, ...]] = {
    "actor": (
        "sag_actor_transitions_total",
        "sag_actor_episodes_total",
        "sag_actor_reward_total",
        "sag_actor_singulated_total",
        "sag_actor_grasp_success_total",
        "sag_actor_grasp_attempts_total",
        "sag_actor_epsilon",
        "sag_actor_weight_version",
        "sag_actor_flow_wait_seconds_total",
    ),
    "learner": (
        "sag_learner_steps_total",
        "sag_learner_loss",
        "sag_learner_td_error_sum",
        "sag_learner_td_error_count",
        "sag_learner_q_mean",
        "sag_learner_q_max",
        "sag_learner_weight_version",
        "sag_learner_batch_wait_seconds_sum",
        "sag_learner_demo_margin_total",
        "sag_learner_demo_samples_total",
    ),
    "replay": (
        "sag_replay_items",
        "sag_replay_inserts_total",
        "sag_replay_samples_total",
        "sag_replay_bytes",
        "sag_replay_lost_items_total",
    ),
    "labeler": ("sag_labeler_acked_total", "sag_labeler_labels_total", "sag_labeler_rejected_total"),
    "router": (),
}
#: recorded for every role (prometheus_client's process collector)
COMMON_METRICS = ("process_resident_memory_bytes", "process_cpu_seconds_total", "process_start_time_seconds")


def row(name: str, role: str, metrics: dict[str, float], t: float) -> dict[str, object]:
    """One history line: the process, seconds since the run started, its recorded values."""
    values = {
        m: total(metrics, m)
        for m in HISTORY_METRICS.get(role, ()) + COMMON_METRICS
        if any(k == m or k.startswith(m + "{") for k in metrics)
    }
    return {"t": round(t, 2), "proc": name, "role": role, "values": values}


def append(path: Path, rows: Iterable[dict[str, object]]) -> None:
    with path.open("a") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")


def role_of(name: str) -> str:
    """``actor-3`` -> ``actor``."""
    return name.rsplit("-", 1)[0] if name.rsplit("-", 1)[-1].isdigit() else name


def record(run_dir: Path, every_s: float, stop: threading.Event) -> None:
    """Scrape every process in ``run_dir/ports.json`` every ``every_s`` until ``stop``."""
    out = run_dir / "history.jsonl"
    t0 = time.monotonic()
    while not stop.is_set():
        try:
            ports = json.loads((run_dir / "ports.json").read_text())["metrics"]
        except (OSError, ValueError, KeyError):
            ports = {}
        rows = []
        for name, port in ports.items():
            if role_of(name) not in HISTORY_METRICS:
                continue
            try:
                rows.append(
                    row(name, role_of(name), scrape(f"http://127.0.0.1:{port}/metrics", 1.0), time.monotonic() - t0)
                )
            except OSError:
                continue
        append(out, rows)
        stop.wait(every_s)


def load(path: Path) -> list[dict]:
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue  # a line cut by a crash
    return rows


def series(rows: list[dict], role: str, metric: str) -> tuple[list[float], list[float]]:
    """(t, value) of ``metric`` summed over the processes of ``role`` at each recording time.

    A process that restarted begins its counters again; its last value before a drop is kept
    as an offset, so counters stay monotone.
    """
    last: dict[str, float] = {}
    offset: dict[str, float] = {}
    by_t: dict[float, dict[str, float]] = {}
    for r in rows:
        if r.get("role") != role or metric not in r.get("values", {}):
            continue
        v = float(r["values"][metric])
        p = r["proc"]
        if metric.endswith("_total") and v < last.get(p, 0.0):
            offset[p] = offset.get(p, 0.0) + last[p]
        last[p] = v
        by_t.setdefault(round(float(r["t"]) / 5.0) * 5.0, {})[p] = v + (
            offset.get(p, 0.0) if metric.endswith("_total") else 0.0
        )
    ts = sorted(by_t)
    agg: dict[str, float] = {}
    out_t, out_v = [], []
    for t in ts:
        agg.update(by_t[t])
        out_t.append(t)
        out_v.append(sum(agg.values()) if metric.endswith("_total") else sum(agg.values()) / len(agg))
    return out_t, out_v


def rate_per(
    num: tuple[list[float], list[float]], den: tuple[list[float], list[float]], window: float = 300.0
) -> tuple[list[float], list[float]]:
    """d(num)/d(den) over a trailing window of ``window`` seconds (e.g. reward per push)."""
    import numpy as np

    tn, vn = num
    td, vd = den
    if not tn or not td:
        return [], []
    t = np.array(td)
    d = np.array(vd)
    n = np.interp(t, np.array(tn), np.array(vn))
    out_t, out_v = [], []
    for i in range(len(t)):
        j = int(np.searchsorted(t, t[i] - window))
        if d[i] - d[j] > 0:
            out_t.append(float(t[i]))
            out_v.append(float((n[i] - n[j]) / (d[i] - d[j])))
    return out_t, out_v


def memory(rows: list[dict], warmup_s: float = 600.0) -> dict[str, dict[str, float | None]]:
    """Per process: resident-memory growth from ``process_resident_memory_bytes``.

    A restart (a new ``process_start_time_seconds``) begins a new life; the longest one is
    measured, without its first ``warmup_s`` seconds (imports, model, buffers filling).
    ``mb_per_h`` / ``pct_per_h`` are least-squares slopes over the rest (per cent of the
    mean RSS), ``late_mb_per_h`` the slope over its second half: a process that plateaus
    shows ``late`` near 0 whatever its early growth.
    """
    from sag.memory import growth_profile

    lives: dict[str, list[tuple[float, int, int]]] = {}
    for r in rows:
        v = r.get("values", {})
        if "process_resident_memory_bytes" not in v:
            continue
        life = int(v.get("process_start_time_seconds", 0.0))
        lives.setdefault(r["proc"], []).append((float(r["t"]), life, int(v["process_resident_memory_bytes"] // 1024)))
    out: dict[str, dict[str, float | None]] = {}
    for proc, samples in sorted(lives.items()):
        prof = growth_profile(samples, warmup_s)
        g, mean = prof["mb_per_h"], prof["mean_mb"]
        out[proc] = {
            **prof,
            "first_mb": samples[0][2] / 1024,
            "last_mb": samples[-1][2] / 1024,
            "pct_per_h": None if g is None or not mean else 100.0 * g / mean,
            "restarts": (prof["lives"] or 1.0) - 1.0,
        }
    return out


def memory_table(mem: dict[str, dict[str, float | None]]) -> str:
    def f(v: float | None, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    from sag.memory import peak_pct

    lines = [
        "| process | first MB | last MB | peak MB | MB/h | % per h | MB/h, 2nd half | peak MB/h | peak % per h "
        "| minutes measured | restarts |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for proc, m in mem.items():
        lines.append(
            f"| {proc} | {f(m['first_mb'], '.0f')} | {f(m['last_mb'], '.0f')} | {f(m['peak_mb'], '.0f')} | "
            f"{f(m['mb_per_h'], '+.1f')} | {f(m['pct_per_h'], '+.1f')} | {f(m['late_mb_per_h'], '+.1f')} | "
            f"{f(m['peak_mb_per_h'], '+.1f')} | {f(peak_pct(m), '+.1f')} | "
            f"{f((m['measured_s'] or 0) / 60, '.0f')} | {f(m['restarts'], '.0f')} |"
        )
    return "\n".join(lines)


def plot(run_dir: Path, out: Path | None = None) -> Path:
    """Draw the run's curves (learner loss and TD error, reward per push, throughput)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = load(run_dir / "history.jsonl")
    if not rows:
        raise SystemExit(f"no history in {run_dir / 'history.jsonl'}")
    out = out or run_dir / "history.png"
    fig, ax = plt.subplots(2, 3, figsize=(16, 7))
    steps = series(rows, "learner", "sag_learner_steps_total")
    trans = series(rows, "actor", "sag_actor_transitions_total")
    m = lambda t: [x / 60.0 for x in t]  # noqa: E731
    loss = series(rows, "learner", "sag_learner_loss")
    ax[0, 0].plot(m(loss[0]), loss[1])
    ax[0, 0].set(title="learner loss (Huber, last batch)", xlabel="minutes", yscale="log")
    td = rate_per(
        series(rows, "learner", "sag_learner_td_error_sum"), series(rows, "learner", "sag_learner_td_error_count")
    )
    ax[0, 1].plot(m(td[0]), td[1])
    ax[0, 1].set(title="mean |TD error| (trailing 5 min)", xlabel="minutes")
    rew = rate_per(series(rows, "actor", "sag_actor_reward_total"), trans)
    ax[1, 0].plot(m(rew[0]), rew[1], label="reward per action")
    sing = series(rows, "actor", "sag_actor_singulated_total")
    if sing[0]:
        ax[1, 0].plot(
            *[
                m(v) if i == 0 else v
                for i, v in enumerate(rate_per(sing, series(rows, "actor", "sag_actor_episodes_total")))
            ],
            label="episodes singulated",
        )
    ax[1, 0].set(title="actors (trailing 5 min, exploration included)", xlabel="minutes")
    ax[1, 0].legend()
    ax[1, 1].plot(m(trans[0]), trans[1], label="transitions")
    ax[1, 1].plot(m(steps[0]), steps[1], label="learner steps")
    ax[1, 1].set(title="throughput (cumulative)", xlabel="minutes")
    ax[1, 1].legend()
    procs = sorted({r["proc"] for r in rows if "process_resident_memory_bytes" in r.get("values", {})})
    for proc in procs:
        pts = [
            (float(r["t"]), r["values"])
            for r in rows
            if r["proc"] == proc and "process_resident_memory_bytes" in r.get("values", {})
        ]
        ax[0, 2].plot(m([t for t, _ in pts]), [v["process_resident_memory_bytes"] / 2**20 for _, v in pts], label=proc)
        cpu = [(t, v["process_cpu_seconds_total"]) for t, v in pts if "process_cpu_seconds_total" in v]
        ax[1, 2].plot(
            m([b[0] for b in cpu[1:]]),
            [max(0.0, (b[1] - a[1]) / max(b[0] - a[0], 1e-9)) for a, b in zip(cpu, cpu[1:])],
            label=proc,
        )
    ax[0, 2].set(title="resident memory (MB)", xlabel="minutes")
    ax[1, 2].set(title="CPU (cores used)", xlabel="minutes")
    if procs:
        ax[0, 2].legend(fontsize=7)
        ax[1, 2].legend(fontsize=7)
    else:  # a history written before the roles exported process_* metrics
        for a in (ax[0, 2], ax[1, 2]):
            a.text(
                0.5,
                0.5,
                "no process_* metrics\nin this history",
                ha="center",
                va="center",
                transform=a.transAxes,
                color="grey",
            )
    fig.suptitle(f"run {run_dir.name}")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="sag history", description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    pr = sub.add_parser("record", help="scrape a running `sag up` into runs/<id>/history.jsonl")
    pr.add_argument("run_dir", type=Path)
    pr.add_argument("--every", type=float, default=30.0, help="seconds between two recordings")
    pr.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = never)")
    pp = sub.add_parser("plot", help="draw runs/<id>/history.png")
    pp.add_argument("run_dir", type=Path)
    pp.add_argument("--out", type=Path, default=None)
    pm = sub.add_parser("memory", help="resident-memory growth of each process of a run")
    pm.add_argument("run_dir", type=Path)
    pm.add_argument("--warmup", type=float, default=600.0, help="seconds of each process left out")
    pm.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args(list(argv or []))
    if args.cmd == "memory":
        mem = memory(load(args.run_dir / "history.jsonl"), args.warmup)
        if not mem:
            print(f"no process_resident_memory_bytes in {args.run_dir / 'history.jsonl'}")
            return 1
        print(memory_table(mem))
        if args.json:
            args.json.write_text(json.dumps(mem, indent=1))
        return 0
    if args.cmd == "record":
        stop = threading.Event()
        if args.duration > 0:
            threading.Timer(args.duration, stop.set).start()
        try:
            record(args.run_dir, args.every, stop)
        except KeyboardInterrupt:
            pass
        return 0
    print(plot(args.run_dir, args.out))
    return 0
