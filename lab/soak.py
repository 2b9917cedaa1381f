"""``sag soak``: run the local cluster, SIGKILL a random role every K seconds, report recoveries.

Runs ``sag up`` as a subprocess (a small config: ``tests/data/cluster.yaml`` by
default), reads the pids of the roles and of redis-server from ``runs/<id>/ports.json``
(the launcher rewrites it on every restart), and every ``--kill-every`` seconds
kills one of them at random with SIGKILL (redis and the router included).  A kill is
*survived* when the launcher has started a new process and it answers within 60 s (its
``/metrics``; redis: its port); the data moves again when the counter of :data:`FLOWS`
that shows the role's traffic (an actor's transitions, replay's inserts, the learner's
steps, a labeler's acks, frame pairs reaching Redis) counts again.

At the end (after a clean stop of ``sag up``) it reports:

* kills made / survived, the time each role took to come back and until its data moved;
* frame pairs lost: pushed by actors (Redis ``entries-added`` of the stream, read from
  the run's AOF after the stop) - acknowledged (distinct entries with a label in the
  labelers' manifests, no longer in the stream) - dead-lettered (``<stream>:dead``) -
  still in Redis (pending or unread).  Target 0;
* transitions: published (each actor process's last counter, summed), resent after a
  restart, dropped by replay as duplicates, lost to crash windows (the "lost N items"
  lines replay logs for sequence gaps; the same numbers feed
  ``sag_replay_lost_items_total``; target 0), items restored and held at the end;
* RSS growth per role, MB per hour (``VmRSS`` of ``/proc/<pid>/status`` sampled
  every 5 s; the least-squares slope over the longest-lived process of the role after
  its warm-up, as a restart resets the memory). The memory bar reads only the roles
  measured for at least ``--min-life`` (15 min): a role killed every few minutes has no
  such life, and is measured by the soak without kills (``--kill-every 0``).

Exits 1 when a role did not come back (or ``sag up`` failed), 0 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

from sag.memory import growth_profile, peak_pct, rss_growth

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "tests" / "data" / "cluster.yaml"
RECOVERY_S = 60.0


#: what shows that data moves through a role again after its kill: the counter and whose it is
#: (``self``: the role's new process; else the sum over every process of that role)
FLOWS = {
    "actor": ("self", "sag_actor_transitions_total"),
    "replay": ("replay", "sag_replay_inserts_total"),
    "learner": ("learner", "sag_learner_steps_total"),
    "labeler": ("self", "sag_labeler_acked_total"),
    "router": ("replay", "sag_replay_inserts_total"),  # transitions reach replay through the router
    "redis": ("actor", "sag_actor_frame_pairs_total"),  # frame pairs reach Redis again
}


@dataclass
class Kill:
    role: str
    pid: int
    at_s: float
    back_after_s: float | None = None
    #: seconds from the kill until the role's data flow (:data:`FLOWS`) counted again
    moves_after_s: float | None = None
    flow_at_back: float | None = None

    @property
    def survived(self) -> bool:
        return self.back_after_s is not None


@dataclass
class SoakResult:
    duration_s: float
    kills: list[Kill] = field(default_factory=list)
    pushed: int = 0
    acked: int = 0
    in_redis: int = 0
    replay_lost: int = 0
    replay_restored: list[int] = field(default_factory=list)
    rss_mb_per_h: dict[str, float | None] = field(default_factory=dict)
    rss_last_mb: dict[str, float] = field(default_factory=dict)
    #: per role, every sample as (seconds since the start, pid, RSS MB): a plateau or a leak is
    #: visible here where one slope is not
    rss_series: dict[str, list[tuple[float, int, float]]] = field(default_factory=dict)
    #: per role, :func:`growth_profile` (whole and second-half slopes, mean, peak)
    rss_profile: dict[str, dict[str, float | None]] = field(default_factory=dict)
    warmup_s: float = 120.0
    #: the shortest measured life (after the warm-up) whose slope the memory bar reads: a role
    #: killed every few minutes has no hour-long life, and a slope over minutes is start-up
    #: (buffers filling to their bounds), not growth; such roles are shown, marked, and left to
    #: the soak without kills (``--kill-every 0``)
    min_life_s: float = 900.0
    up_rc: int | None = None
    dead_lettered: int = 0
    #: transitions: the actors' counters (the last scrape of every actor process, summed), what
    #: replay dropped as already held, and what its last process holds at the end
    published: int = 0
    resent: int = 0
    duplicates: int = 0
    held_at_end: int = 0

    @property
    def frames_lost(self) -> int:
        return self.pushed - self.acked - self.dead_lettered - self.in_redis

    @property
    def ok(self) -> bool:
        return all(k.survived for k in self.kills) and self.up_rc == 0

    @property
    def meets_bar(self) -> bool:
        """The issue's bar: every role back, nothing lost, memory under 5 % per hour (on the roles
        that lived ``min_life_s``; with none of them the memory part is not measured, so not met)."""
        held, _ = memory_held(self)
        pct = [v for v in held.values() if v is not None]
        return self.ok and self.frames_lost == 0 and self.replay_lost == 0 and bool(held) and all(v < 5.0 for v in pct)


# ---------------------------------------------------------------- helpers (also used by the tests)
def read_ports(run_dir: Path) -> dict:
    try:
        return json.loads((Path(run_dir) / "ports.json").read_text())
    except (OSError, ValueError):
        return {}


def rss_kb(pid: int) -> int | None:
    """VmRSS of a process in kB (None when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def live_pids(doc: dict) -> dict[str, int]:
    """Every killable process of ports.json: the roles' and redis-server's."""
    pids = {k: int(v) for k, v in doc.get("pids", {}).items()}
    if doc.get("redis_pid"):
        pids["redis"] = int(doc["redis_pid"])
    return pids


def port_open(port: int | None, timeout: float = 1.0) -> bool:
    if not port:
        return False
    try:
        with socket.create_connection(("127.0.0.1", int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def is_back(role: str, doc: dict, old_pid: int) -> bool:
    """A new process of ``role`` runs and answers (redis: its port; a role: its /metrics)."""
    pid = live_pids(doc).get(role)
    if not pid or pid == old_pid:
        return False
    if role == "redis":
        return port_open(doc.get("redis_port"))
    return metrics_up(doc.get("metrics", {}).get(role, 0))


def flow_value(role: str, samples: dict[str, dict[str, float]]) -> float | None:
    """The counter of :data:`FLOWS` that shows data moving through ``role``, from the latest
    scrape of every role (None when no process of it answered)."""
    from sag.metrics import total

    whose, metric = FLOWS[role.split("-")[0]]
    names = [role] if whose == "self" else [r for r in samples if r.split("-")[0] == whose]
    values = [total(samples[r], metric) for r in names if r in samples]
    return sum(values) if values else None


def scrape_roles(doc: dict) -> dict[str, dict[str, float]]:
    """The /metrics of every role in ports.json that answers (the launcher left out)."""
    from sag.metrics import scrape

    out = {}
    for role, port in doc.get("metrics", {}).items():
        if role == "launcher":
            continue
        try:
            out[role] = scrape(f"http://127.0.0.1:{port}/metrics", timeout=1.0)
        except OSError:
            continue
    return out


def metrics_up(port: int, timeout: float = 1.0) -> bool:
    from sag.metrics import scrape

    try:
        return bool(scrape(f"http://127.0.0.1:{port}/metrics", timeout=timeout))
    except OSError:
        return False


def replay_log_figures(run_dir: Path) -> tuple[int, list[int]]:
    """(items lost to crash windows, items restored at each start) from replay's log."""
    try:
        text = (Path(run_dir) / "logs" / "replay.log").read_text(errors="replace")
    except OSError:
        return 0, []
    lost = sum(int(n) for n in re.findall(r"lost (\d+) items", text))
    restored = [int(n) for n in re.findall(r"restored (\d+) items from", text)]
    return lost, restored


def manifest_entries(run_dir: Path) -> set[str]:
    """Stream entry ids the labelers wrote a result for (every consumer's manifest)."""
    ids: set[str] = set()
    for path in (Path(run_dir) / "labels").glob("*/manifest.jsonl"):
        for line in path.read_text(errors="replace").splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # a line cut by a SIGKILL
            if isinstance(rec, dict) and isinstance(rec.get("entry"), str):
                ids.add(rec["entry"])
    return ids


def frame_accounting(r, key: str, run_dir: Path) -> tuple[int, int, int, int]:
    """(pushed, acknowledged with a label, dead-lettered, still in the stream) for a quiescent
    stream ``key`` on client ``r``; the dead letters are ``key:dead`` (sag.store.FrameStream)."""
    try:
        pushed = int(r.xinfo_stream(key)["entries-added"])
    except Exception:  # no stream: nothing was pushed
        return 0, 0, 0, 0
    in_stream = {(e[0].decode() if isinstance(e[0], bytes) else e[0]) for e in r.xrange(key)}
    dead = set()
    for _, fields in r.xrange(f"{key}:dead"):
        entry = fields.get(b"entry", fields.get("entry"))
        dead.add(entry.decode() if isinstance(entry, bytes) else str(entry))
    acked = len(manifest_entries(run_dir) - in_stream - dead)
    return pushed, acked, len(dead - in_stream), len(in_stream)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def offline_frame_accounting(
    run_dir: Path, run_id: str, password: str, stream: str = "framepairs"
) -> tuple[int, int, int, int]:
    """Start a redis-server on the stopped run's AOF (its own port), account, stop it."""
    import redis

    exe = shutil.which("redis-server")
    data = Path(run_dir) / "redis"
    if exe is None or not data.is_dir():
        return 0, 0, 0, 0
    port = _free_port()
    proc = subprocess.Popen(
        [
            exe,
            "--port",
            str(port),
            "--bind",
            "127.0.0.1",
            "--dir",
            str(data.resolve()),
            "--appendonly",
            "yes",
            "--save",
            "",
            "--requirepass",
            password,
            "--logfile",
            "redis-soak.log",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        r = redis.Redis(host="127.0.0.1", port=port, password=password, socket_timeout=5)
        deadline = time.monotonic() + 30
        while True:
            try:
                r.ping()
                break
            except (redis.ConnectionError, redis.BusyLoadingError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        return frame_accounting(r, f"sag:{run_id}:{stream}", run_dir)
    finally:
        proc.terminate()
        proc.wait(10)


def growth_percent_per_h(res: "SoakResult") -> dict[str, float | None]:
    """MB/h as a percentage of the role's last RSS (the issue's target: under 5 % per hour)."""
    return {
        role: (None if g is None or not res.rss_last_mb.get(role) else 100.0 * g / res.rss_last_mb[role])
        for role, g in res.rss_mb_per_h.items()
    }


def memory_held(res: "SoakResult") -> tuple[dict[str, float | None], dict[str, float]]:
    """The roles the memory bar reads (role -> % per hour) and those whose longest measured life was
    shorter than ``res.min_life_s`` (role -> seconds measured). A role without a profile is held
    to the bar (the stricter reading)."""
    held: dict[str, float | None] = {}
    short: dict[str, float] = {}
    for role, v in growth_percent_per_h(res).items():
        measured = res.rss_profile.get(role, {}).get("measured_s")
        if measured is not None and measured < res.min_life_s:
            short[role] = float(measured)
        else:
            held[role] = v
    return held, short


# ---------------------------------------------------------------- the soak
def soak(
    duration: float,
    kill_every: float,
    config: str,
    actors: int,
    runs_dir: Path,
    run_id: str,
    seed: int,
    roles: Sequence[str] | None = None,
    log=print,
    warmup_s: float = 120.0,
    sets: Sequence[str] = (),
    min_life_s: float = 900.0,
    labelers: int = 1,
) -> SoakResult:
    rng = random.Random(seed)
    password = secrets.token_hex(12)
    run_dir = runs_dir / run_id
    cmd = [
        sys.executable,
        "-m",
        "sag.cli",
        "up",
        "--config",
        config,
        "--actors",
        str(actors),
        "--labelers",
        str(labelers),
        "--run-id",
        run_id,
        "--max-restarts",
        "1000",
        "--set",
        f"run.runs_dir={runs_dir}",
        "--set",
        f"redis.password={password}",
        "--set",
        "labeler.claim_idle_ms=5000",
        *[a for kv in sets for a in ("--set", kv)],
    ]
    runs_dir.mkdir(parents=True, exist_ok=True)
    up_log = open(runs_dir / f"{run_id}-up.log", "w")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    up = subprocess.Popen(cmd, cwd=ROOT, stdout=up_log, stderr=subprocess.STDOUT, env=env)
    res = SoakResult(duration_s=duration, warmup_s=warmup_s, min_life_s=min_life_s)
    rss: dict[str, list[tuple[float, int, int]]] = {}
    t_start = time.monotonic()
    try:
        want = {"router", "replay", "learner", *(f"labeler-{i}" for i in range(labelers))}
        want |= {f"actor-{i}" for i in range(actors)}
        deadline = time.monotonic() + 120
        while not want <= set(read_ports(run_dir).get("pids", {})):
            if time.monotonic() > deadline or up.poll() is not None:
                raise RuntimeError(f"sag up did not start every role; see {up_log.name}")
            time.sleep(0.5)
        if kill_every > 0:
            log(f"soak: run {run_id} up; killing a random role every {kill_every:.0f}s for {duration:.0f}s")
        else:
            log(f"soak: run {run_id} up; no kills, every process lives the whole {duration:.0f}s")
        t_start = time.monotonic()
        next_kill = t_start + kill_every if kill_every > 0 else float("inf")
        pending: list[Kill] = []
        flowing: list[Kill] = []  # back, waiting for their data to move again
        last_by_pid: dict[tuple[str, int], dict[str, float]] = {}
        while time.monotonic() - t_start <= duration + 1 and up.poll() is None:
            doc = read_ports(run_dir)
            pids = live_pids(doc)
            now = time.monotonic()
            for name, pid in pids.items():
                kb = rss_kb(pid)
                if kb is not None:
                    rss.setdefault(name, []).append((now, pid, kb))
            samples = scrape_roles(doc)
            for name, s in samples.items():
                if name in pids:
                    last_by_pid[(name, pids[name])] = s
            for k in list(pending):
                if is_back(k.role, doc, k.pid):
                    k.back_after_s = time.monotonic() - t_start - k.at_s
                    k.flow_at_back = flow_value(k.role, scrape_roles(doc))
                    log(f"soak: {k.role} back after {k.back_after_s:.1f}s (pid {live_pids(doc).get(k.role)})")
                    pending.remove(k)
                    flowing.append(k)
                elif time.monotonic() - t_start - k.at_s > RECOVERY_S:
                    log(f"soak: {k.role} did NOT come back within {RECOVERY_S:.0f}s")
                    pending.remove(k)
            for k in list(flowing):
                v = flow_value(k.role, samples)
                if v is not None and (k.flow_at_back is None or v > k.flow_at_back):
                    k.moves_after_s = time.monotonic() - t_start - k.at_s
                    log(f"soak: data moves through {k.role} again {k.moves_after_s:.1f}s after its kill")
                    flowing.remove(k)
                elif time.monotonic() - t_start - k.at_s > 2 * RECOVERY_S:
                    log(f"soak: no data through {k.role} within {2 * RECOVERY_S:.0f}s of its kill")
                    flowing.remove(k)
            if now >= next_kill:
                choices = sorted(r for r in pids if roles is None or r in roles or r.split("-")[0] in roles)
                busy = {k.role for k in pending}
                choices = [c for c in choices if c not in busy] or choices
                role = rng.choice(choices)
                try:
                    os.kill(pids[role], signal.SIGKILL)
                    k = Kill(role, pids[role], time.monotonic() - t_start)
                    res.kills.append(k)
                    pending.append(k)
                    log(f"soak: t={k.at_s:.0f}s SIGKILL {role} (pid {k.pid})")
                except ProcessLookupError:
                    pass
                next_kill += kill_every
            time.sleep(5.0 if not (pending or flowing) else 1.0)
        # the last kill gets its full recovery window
        deadline = time.monotonic() + 2 * RECOVERY_S
        while (pending or flowing) and time.monotonic() < deadline and up.poll() is None:
            doc = read_ports(run_dir)
            samples = scrape_roles(doc)
            for k in list(pending):
                if is_back(k.role, doc, k.pid):
                    k.back_after_s = time.monotonic() - t_start - k.at_s
                    k.flow_at_back = flow_value(k.role, samples)
                    pending.remove(k)
                    flowing.append(k)
                elif time.monotonic() - t_start - k.at_s > RECOVERY_S:
                    pending.remove(k)
            for k in list(flowing):
                v = flow_value(k.role, samples)
                if v is not None and (k.flow_at_back is None or v > k.flow_at_back):
                    k.moves_after_s = time.monotonic() - t_start - k.at_s
                    flowing.remove(k)
            time.sleep(1.0)
        # the final counters, just before the stop
        doc = read_ports(run_dir)
        pids = live_pids(doc)
        for name, s in scrape_roles(doc).items():
            if name in pids:
                last_by_pid[(name, pids[name])] = s
        _transition_figures(res, last_by_pid)
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                res.up_rc = up.wait(180)
            except subprocess.TimeoutExpired:
                up.kill()
                res.up_rc = up.wait()
        else:
            res.up_rc = up.returncode
        up_log.close()
    res.duration_s = time.monotonic() - t_start
    res.pushed, res.acked, res.dead_lettered, res.in_redis = offline_frame_accounting(run_dir, run_id, password)
    res.replay_lost, res.replay_restored = replay_log_figures(run_dir)
    if rss:
        res.rss_mb_per_h, res.rss_last_mb = rss_growth(rss, warmup_s)
        res.rss_profile = {role: growth_profile(rows, warmup_s) for role, rows in rss.items()}
        res.rss_series = {
            role: [(round(t - t_start, 1), pid, round(kb / 1024, 1)) for t, pid, kb in rows]
            for role, rows in rss.items()
        }
    return res


def _transition_figures(res: SoakResult, last_by_pid: dict[tuple[str, int], dict[str, float]]) -> None:
    """Transitions published (every actor process's last counters, summed), resent, dropped by
    replay as duplicates (every replay process), and held by the last replay process."""
    from sag.metrics import total

    def kind(role: str) -> str:
        return role.split("-")[0]

    actors = [s for (role, _), s in last_by_pid.items() if kind(role) == "actor"]
    replays = [(pid, s) for (role, pid), s in last_by_pid.items() if role == "replay"]
    res.published = int(sum(total(s, "sag_actor_transitions_total") for s in actors))
    res.resent = int(sum(total(s, "sag_actor_transitions_resent_total") for s in actors))
    res.duplicates = int(sum(total(s, "sag_replay_duplicates_total") for _, s in replays))
    if replays:
        res.held_at_end = int(total(replays[-1][1], "sag_replay_items"))


def table(res: SoakResult) -> str:
    survived = sum(k.survived for k in res.kills)
    backs = [k.back_after_s for k in res.kills if k.survived]
    rows = [
        f"{'soak figure':<44} {'value':>12}",
        f"{'duration (s)':<44} {res.duration_s:>12.0f}",
        f"{'kills made':<44} {len(res.kills):>12}",
        f"{'kills survived (back within 60 s)':<44} {survived:>12}",
        f"{'slowest recovery (s)':<44} {max(backs, default=0):>12.1f}",
        f"{'frame pairs pushed by actors':<44} {res.pushed:>12}",
        f"{'frame pairs acknowledged (labelled)':<44} {res.acked:>12}",
        f"{'frame pairs dead-lettered':<44} {res.dead_lettered:>12}",
        f"{'frame pairs still in Redis':<44} {res.in_redis:>12}",
        f"{'frame pairs lost (target 0)':<44} {res.frames_lost:>12}",
        f"{'transitions published (actor counters)':<44} {res.published:>12}",
        f"{'transitions resent after a restart':<44} {res.resent:>12}",
        f"{'duplicates replay dropped':<44} {res.duplicates:>12}",
        f"{'transitions replay lost (seq gaps)':<44} {res.replay_lost:>12}",
        f"{'items replay holds at the end':<44} {res.held_at_end:>12}",
        f"{'items replay restored (per restart)':<44} {','.join(map(str, res.replay_restored)) or '-':>12}",
        "",
        f"{'kill':<6} {'role':<10} {'t (s)':>7} {'back after (s)':>15} {'data moves after (s)':>21}",
    ]

    def secs(v: float | None, missing: str) -> str:
        return missing if v is None else f"{v:.1f}"

    rows += [
        f"{i:<6} {k.role:<10} {k.at_s:>7.0f} {secs(k.back_after_s, 'NOT BACK'):>15} "
        f"{secs(k.moves_after_s, 'no' if k.survived else '-'):>21}"
        for i, k in enumerate(res.kills, 1)
    ]
    by_role: dict[str, list[float]] = {}
    for k in res.kills:
        if k.moves_after_s is not None:
            by_role.setdefault(k.role.split("-")[0], []).append(k.moves_after_s)
    rows += ["", f"{'role':<10} {'kills':>6} {'data moves again after (s): median':>36} {'max':>7}"]
    for role in sorted({k.role.split("-")[0] for k in res.kills}):
        v = sorted(by_role.get(role, []))
        n = sum(1 for k in res.kills if k.role.split("-")[0] == role)
        med = f"{v[len(v) // 2]:.1f}" if v else "-"
        rows.append(f"{role:<10} {n:>6} {med:>36} {(f'{v[-1]:.1f}' if v else '-'):>7}")
    rows += [
        "",
        f"RSS of each role's longest-lived process, after its first {res.warmup_s:.0f} s",
        f"{'role':<10} {'last MB':>8} {'peak MB':>8} {'MB/h':>8} {'% per h':>8} {'MB/h, 2nd half':>15} "
        f"{'peak MB/h':>10} {'peak %/h':>9} {'measured min':>13}",
    ]
    pct = growth_percent_per_h(res)
    _, short = memory_held(res)

    def f(v: float | None, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    for role in sorted(res.rss_last_mb):
        prof = res.rss_profile.get(role, {})
        minutes = None if prof.get("measured_s") is None else prof["measured_s"] / 60
        rows.append(
            f"{role:<10} {res.rss_last_mb[role]:>8.0f} {f(prof.get('peak_mb'), '.0f'):>8} "
            f"{f(res.rss_mb_per_h.get(role), '+.1f'):>8} {f(pct.get(role), '+.1f'):>8} "
            f"{f(prof.get('late_mb_per_h'), '+.1f'):>15} {f(prof.get('peak_mb_per_h'), '+.1f'):>10} "
            f"{f(peak_pct(prof), '+.1f'):>9} "
            f"{f(minutes, '.1f'):>12}{'*' if role in short else ' '}"
        )
    if short:
        rows.append(
            f"* measured for under {res.min_life_s / 60:.0f} min (its lives end in kills): shown, not read by the "
            "memory bar; the soak without kills (--kill-every 0) measures it"
        )
    rows.append(f"\nsag up exit code {res.up_rc}; {'OK' if res.ok else 'FAILED: a role did not come back'}")
    held, _ = memory_held(res)
    why = "" if held else f" (memory not measured: no role lived {res.min_life_s / 60:.0f} min)"
    rows.append("bar (every role back, 0 lost, memory < 5 %/h): " + ("met" if res.meets_bar else "NOT met" + why))
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="sag soak",
        description=(
            "Run `sag up`, SIGKILL a random role every K seconds, and report kills survived, acknowledged "
            "frame pairs lost, replay items lost and RSS growth per role. Exits 1 if a role did not come back."
        ),
    )
    p.add_argument("--duration", type=float, default=360, help="seconds of killing (default 360)")
    p.add_argument(
        "--kill-every",
        type=float,
        default=60,
        help="seconds between kills (default 60); 0: no kills (memory measured over whole lives)",
    )
    p.add_argument("--json", default="", metavar="FILE", help="also write the figures to FILE")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="the cluster's config (default %(default)s)")
    p.add_argument("--actors", type=int, default=2)
    p.add_argument(
        "--labelers",
        type=int,
        default=1,
        help="labeler processes (default 1; a soak whose labelling falls behind measures the backlog in Redis)",
    )
    p.add_argument("--roles", default="", help="comma-separated roles to kill from (default: all)")
    p.add_argument("--runs-dir", default="", help="where the run goes (default: a temporary folder)")
    p.add_argument("--run-id", default="", help="run id (default soak-<time>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--warmup",
        type=float,
        default=120.0,
        help="seconds of each process's life left out of its memory growth (start-up)",
    )
    p.add_argument(
        "--min-life",
        type=float,
        default=900.0,
        help="seconds a process must be measured (after --warmup) for the memory bar to read its growth "
        "(default %(default)s; shorter lives are shown and marked)",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="passed to sag up (repeatable)",
    )
    args = p.parse_args(argv)
    if args.duration <= 0:
        p.error(f"--duration must be above 0 seconds, got {args.duration:g}")
    if args.kill_every < 0:
        p.error(f"--kill-every {args.kill_every:g} is below 0 (0: no kills)")
    if args.actors < 1:
        p.error(f"--actors {args.actors} is below 1")
    if args.labelers < 1:
        p.error(f"--labelers {args.labelers} is below 1")
    if args.warmup < 0:
        p.error(f"--warmup {args.warmup:g} is below 0")
    if args.min_life < 0:
        p.error(f"--min-life {args.min_life:g} is below 0")
    runs_dir = Path(args.runs_dir) if args.runs_dir else Path(tempfile.mkdtemp(prefix="sag-soak-"))
    run_id = args.run_id or f"soak-{int(time.time())}"
    res = soak(
        args.duration,
        args.kill_every,
        args.config,
        args.actors,
        runs_dir,
        run_id,
        args.seed,
        roles=[r for r in args.roles.split(",") if r] or None,
        log=lambda s: print(s, flush=True),
        warmup_s=args.warmup,
        sets=args.sets,
        min_life_s=args.min_life,
        labelers=args.labelers,
    )
    print(table(res), flush=True)
    print(f"run folder: {runs_dir / run_id}")
    if args.json:
        doc = {
            **asdict(res),
            "frames_lost": res.frames_lost,
            "ok": res.ok,
            "kills_survived": sum(k.survived for k in res.kills),
            "meets_bar": res.meets_bar,
            "rss_percent_per_h": growth_percent_per_h(res),
            "memory_not_read_s": memory_held(res)[1],
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0 if res.ok else 1
