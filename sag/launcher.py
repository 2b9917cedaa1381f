"""``sag up``: the whole local cluster as separate processes.

Starts the Zenoh router (user/password authentication with a fresh password per role
and ``deploy/zenoh/acl.json5``, files readable by the owner only; ``--no-auth`` opens it),
its own ``redis-server`` (free port, password, data under the run's folder), replay,
learner, N actors and the labeler(s) with the commands of :mod:`sag.topology`; streams
their logs with a prefix (and keeps a copy under ``runs/<run_id>/logs/``); restarts a role that dies with backoff
(``--max-restarts``), or exits non-zero naming it; scales actors while running
(``sag scale`` writes ``runs/<run_id>/control/actors``; SIGUSR1 adds one,
SIGUSR2 removes one); stops everything on Ctrl-C, SIGTERM or the end of
``--duration`` and prints what every role did.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from sag.config import Config, dump_yaml
from sag.metrics import Metrics, parse_metrics, scrape, total
from sag.ports import free_port, wait_port
from sag.topology import TOPOLOGY

log = logging.getLogger("sag.up")


@dataclass
class Proc:
    """One running role instance."""

    role: str
    index: int
    env: dict[str, str]
    metrics_port: int
    popen: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    stopping: bool = False
    log_file: IO[str] | None = None
    final_file: Path | None = None
    last_metrics: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.role if self.role in ("router", "replay", "learner") else f"{self.role}-{self.index}"


#: jemalloc's options for redis-server (Debian links the system libjemalloc, which reads
#: MALLOC_CONF): freed pages go back to the OS at once instead of after 10 s, so its resident
#: memory follows what the stream holds (frame pairs pass through: added, labelled, deleted)
#: rather than what passed through in the last seconds. An operator's own MALLOC_CONF wins.
REDIS_MALLOC_CONF = "dirty_decay_ms:0,muzzy_decay_ms:0"


class RedisServer:
    """A private redis-server for the run (free port, password, AOF under the run dir)."""

    def __init__(self, run_dir: Path, port: int, password: str) -> None:
        exe = shutil.which("redis-server")
        if exe is None:
            raise SystemExit(
                "redis-server is not installed: `sudo apt-get install -y redis-server` "
                "(or run `make`, which installs it when run as root)"
            )
        self.data = run_dir / "redis"
        self.data.mkdir(parents=True, exist_ok=True)
        self.exe, self.port, self.password = exe, port, password
        self.restarts = 0
        self.popen = self._start()
        if not wait_port(port, 10):
            raise SystemExit(f"redis-server did not start on port {port}: see {self.data}/redis.log")

    def _start(self) -> subprocess.Popen:
        return subprocess.Popen(
            [
                self.exe,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--dir",
                str(self.data.resolve()),
                "--appendonly",
                "yes",
                "--save",
                "",
                "--requirepass",
                self.password,
                "--protected-mode",
                "yes",
                "--logfile",
                "redis.log",
            ],
            env={"MALLOC_CONF": REDIS_MALLOC_CONF, **os.environ},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )

    def restart_if_dead(self) -> bool:
        """Start redis-server again on the same port, password and AOF (the stream's entries
        come back from it) when it has exited; True when it did. Supervised like every role."""
        if self.popen.poll() is None:
            return False
        log.warning(
            "redis-server exited with code %s; restarting it on port %d (AOF in %s)",
            self.popen.returncode,
            self.port,
            self.data,
        )
        self.restarts += 1
        self.popen = self._start()
        if not wait_port(self.port, 10):
            log.error("redis-server did not come back on port %d: see %s/redis.log", self.port, self.data)
        return True

    def stop(self) -> None:
        self.popen.terminate()
        try:
            self.popen.wait(10)
        except subprocess.TimeoutExpired:
            self.popen.kill()


#: the Zenoh ACL of every cluster (compose's router reads the same file)
ACL_FILE = Path(__file__).resolve().parent.parent / "deploy" / "zenoh" / "acl.json5"
#: the roles that log in to the router (its subjects in the ACL are these user names)
BUS_USERS = ("actor", "learner", "replay", "labeler")


@dataclass(frozen=True)
class BusAuth:
    """A run's router credentials: ``users_file`` (``user:password`` lines, Zenoh's dictionary
    file) and the ACL copy beside it, both readable by the owner only."""

    users_file: Path
    acl_file: Path
    passwords: dict[str, str]


def write_bus_credentials(folder: Path) -> BusAuth:
    """A fresh random password for each of :data:`BUS_USERS`; the ACL copied beside them."""
    if not ACL_FILE.is_file():
        raise SystemExit(f"sag up: the router's ACL {ACL_FILE} is missing (or run with --no-auth)")
    passwords = {user: secrets.token_hex(16) for user in BUS_USERS}
    users, acl = folder / "zenoh-users.txt", folder / "zenoh-acl.json5"
    for path, text in ((users, "".join(f"{u}:{pw}\n" for u, pw in passwords.items())), (acl, ACL_FILE.read_text())):
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
    return BusAuth(users, acl, passwords)


def read_bus_credentials(run_dir: Path, user: str) -> tuple[str, str]:
    """(user, password) of ``user`` from a running cluster's users file (for tools and tests that
    join it as that role); ("", "") when the run has an open router."""
    doc = json.loads((Path(run_dir) / "ports.json").read_text())
    if not doc.get("bus_users"):
        return "", ""
    for line in Path(doc["bus_users"]).read_text().splitlines():
        name, _, pw = line.partition(":")
        if name == user:
            return name, pw
    raise KeyError(f"no router user {user!r} in {doc['bus_users']}")


class Cluster:
    """The processes of one ``sag up`` run."""

    def __init__(
        self,
        cfg: Config,
        config_path: str | None,
        sets: list[str],
        actors: int,
        labelers: int,
        max_restarts: int,
        auth: bool = True,
    ) -> None:
        self.cfg = cfg
        self.run_dir = cfg.run.run_dir
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "control").mkdir(parents=True, exist_ok=True)
        # fresh router credentials per role and the ACL, owner-only (None: an open router)
        self.bus_auth = write_bus_credentials(self.run_dir / "control") if auth else None
        self.max_restarts = max_restarts
        self.procs: list[Proc] = []
        self.failed: str | None = None
        self.stop = threading.Event()
        self.started_at = time.monotonic()
        self.router_port = free_port()
        self.redis = RedisServer(self.run_dir, free_port(), cfg.redis.password or secrets.token_hex(16))
        self.base_env = self._base_env(config_path, sets)
        self.counts = {"router": 1, "replay": 1, "learner": 1, "actor": actors, "labeler": labelers}
        self._lock = threading.Lock()
        # the effective configuration of the run (secrets redacted), for whoever repeats it
        argv = sys.argv[1:]
        argv = argv[1:] if argv[:1] == ["up"] else argv  # run as `python -m sag.cli up ...`
        (self.run_dir / "config.yaml").write_text(f"# sag up {shlex.join(argv)}\n" + dump_yaml(cfg, redact=True))
        self.scale_file = self.run_dir / "control" / "actors"
        self.scale_file.write_text(str(actors))
        self.metrics = Metrics("launcher")
        self.m_actors = self.metrics.gauge("actors", "Actor processes running (the scaling target)")
        self.m_restarts = self.metrics.counter("restarts_total", "Role restarts after an unexpected exit", ["role"])
        self.metrics_port = free_port()
        self.metrics.serve("127.0.0.1", self.metrics_port)

    def _base_env(self, config_path: str | None, sets: list[str]) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SAG_")}
        env.update(
            {
                "SAG_RUN_RUN_ID": self.cfg.run.run_id,
                "SAG_RUN_RUNS_DIR": str(Path(self.cfg.run.runs_dir).resolve()),
                "SAG_BUS_CONNECT": f"[tcp/127.0.0.1:{self.router_port}]",
                "SAG_BUS_LISTEN": f"[tcp/127.0.0.1:{self.router_port}]",
                "SAG_REDIS_HOST": "127.0.0.1",
                "SAG_REDIS_PORT": str(self.redis.port),
                "SAG_REDIS_PASSWORD": self.redis.password,
                "SAG_METRICS_HOST": "127.0.0.1",
                "PYTHONUNBUFFERED": "1",
            }
        )
        # the launcher's own --config/--set reach every role the same way
        if config_path:
            env["SAG_CONFIG_FILE"] = str(Path(config_path).resolve())
        if sets:
            env["SAG_SETS"] = "\n".join(sets)
        return env

    # ------------------------------------------------------------ processes
    def _command(self, role: str) -> list[str]:
        spec = next(s for s in TOPOLOGY if s.name == role)
        extra = []
        if role == "router" and self.bus_auth is not None:
            extra = ["--auth-file", str(self.bus_auth.users_file), "--acl-file", str(self.bus_auth.acl_file)]
        return [sys.executable, "-m", "sag.cli", *spec.command, *extra]

    def add(self, role: str, index: int) -> Proc:
        port = free_port()
        env = {**self.base_env, "SAG_METRICS_PORT": str(port)}
        if role == "actor":
            env.update({"SAG_ACTOR_INDEX": str(index), "SAG_ACTOR_ACTOR_ID": f"actor-{index}"})
        if role == "labeler":
            env["SAG_LABELER_CONSUMER"] = f"labeler-{index}"
        if self.bus_auth is not None and role in self.bus_auth.passwords:
            env.update({"SAG_BUS_USER": role, "SAG_BUS_PASSWORD": self.bus_auth.passwords[role]})
        proc = Proc(role, index, env, port)
        # where the role leaves its last metrics as it stops (read for the summary)
        (self.run_dir / "metrics").mkdir(exist_ok=True)
        proc.final_file = self.run_dir / "metrics" / f"{proc.name}.prom"
        env["SAG_METRICS_FINAL_FILE"] = str(proc.final_file)
        proc.log_file = open(self.run_dir / "logs" / f"{proc.name}.log", "a")
        self._spawn(proc)
        with self._lock:
            self.procs.append(proc)
        self._write_ports()
        return proc

    def _write_ports(self) -> None:
        """runs/<id>/ports.json: every instance's metrics port and pid, the router and redis (for tools and tests).

        Rewritten on every (re)start, so ``pids`` always names the running processes
        (``sag soak`` and the reliability tests kill them from there).
        """
        with self._lock:
            live = [p for p in self.procs if not p.stopping]
        ports = {p.name: p.metrics_port for p in live}
        ports["launcher"] = self.metrics_port
        self.m_actors.set(sum(1 for p in live if p.role == "actor"))
        pids = {p.name: p.popen.pid for p in live if p.popen is not None}
        restarts = {p.name: p.restarts for p in live}
        doc = {
            "metrics": ports,
            "pids": pids,
            "restarts": restarts,
            "launcher_pid": os.getpid(),
            "router": f"tcp/127.0.0.1:{self.router_port}",
            "redis_port": self.redis.port,
            "redis_pid": self.redis.popen.pid,
            "bus_users": str(self.bus_auth.users_file) if self.bus_auth else None,
        }
        tmp = self.run_dir / "ports.json.tmp"
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.run_dir / "ports.json")

    def _spawn(self, proc: Proc) -> None:
        if proc.final_file is not None:
            proc.final_file.unlink(missing_ok=True)  # a file left by an earlier life is not this one's
        proc.popen = subprocess.Popen(
            self._command(proc.role),
            env=proc.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        threading.Thread(target=self._pump, args=(proc, proc.popen), daemon=True).start()

    def _pump(self, proc: Proc, popen: subprocess.Popen) -> None:
        prefix = f"[{proc.name:>9}] "
        for line in popen.stdout:  # type: ignore[union-attr]
            sys.stdout.write(prefix + line)
            if proc.log_file:
                proc.log_file.write(line)
                proc.log_file.flush()

    def start(self) -> None:
        for spec in TOPOLOGY:
            for i in range(self.counts[spec.name]):
                self.add(spec.name, i)
            time.sleep(1.0 if spec.name == "router" else 0.2)

    def scale_actors(self, n: int) -> None:
        """Add or remove actors until ``n`` are running."""
        with self._lock:
            actors = [p for p in self.procs if p.role == "actor" and not p.stopping]
        for i in range(len(actors), n):
            idx = max([p.index for p in self.procs if p.role == "actor"], default=-1) + 1
            log.info("scaling up: starting actor-%d", idx)
            self.add("actor", idx)
        for p in actors[n:][::-1]:
            log.info("scaling down: stopping %s", p.name)
            self._terminate(p)
        self._write_ports()

    def _terminate(self, p: Proc) -> None:
        p.stopping = True
        if p.popen and p.popen.poll() is None:
            p.popen.send_signal(signal.SIGTERM)

    # ------------------------------------------------------------ supervision
    def supervise(self, duration: float) -> None:
        end = time.monotonic() + duration if duration > 0 else float("inf")
        last_scrape = last_history = 0.0
        every = self.cfg.run.history_every_s
        while not self.stop.is_set() and time.monotonic() < end:
            if self.redis.restart_if_dead():
                self.m_restarts.labels(role="redis").inc()
                self._write_ports()  # its new pid
            self._check_procs()
            self._check_scale_file()
            if time.monotonic() - last_scrape > 5:
                self._scrape_all()
                last_scrape = time.monotonic()
            if every > 0 and time.monotonic() - last_history >= every:
                self._record_history()
                last_history = time.monotonic()
            if self.failed:
                return
            self.stop.wait(0.5)

    def _check_procs(self) -> None:
        now = time.monotonic()
        for p in list(self.procs):
            rc = p.popen.poll() if p.popen else None
            if rc is None or p.stopping and rc is not None:
                continue
            if p.next_start == 0.0:
                if rc == 0 and p.role == "learner" and self.cfg.learner.max_steps > 0:
                    # the learner stops itself at learner.max_steps: the run is done
                    log.info("learner reached learner.max_steps = %d; stopping the run", self.cfg.learner.max_steps)
                    p.stopping = True
                    self.stop.set()
                    return
                if p.restarts >= self.max_restarts:
                    self.failed = f"{p.name} exited with code {rc} ({p.restarts} restarts used)"
                    log.error("%s", self.failed)
                    return
                p.next_start = now + min(2**p.restarts, 30)
                log.warning("%s exited with code %s; restarting in %.0fs", p.name, rc, p.next_start - now)
            elif now >= p.next_start:
                p.restarts += 1
                self.m_restarts.labels(role=p.role).inc()
                p.next_start = 0.0
                self._spawn(p)
                self._write_ports()

    def _check_scale_file(self) -> None:
        try:
            want = int(self.scale_file.read_text().strip())
        except (OSError, ValueError):
            return
        have = sum(1 for p in self.procs if p.role == "actor" and not p.stopping)
        if want != have and want >= 0:
            self.scale_actors(want)

    def _scrape_all(self) -> None:
        for p in self.procs:
            if p.popen and p.popen.poll() is None:
                try:
                    p.last_metrics = scrape(f"http://127.0.0.1:{p.metrics_port}/metrics", timeout=1.0)
                except OSError:
                    pass

    def _record_history(self) -> None:
        """One line per live role process in ``runs/<id>/history.jsonl`` (see sag.history)."""
        from sag.history import append, row

        t = time.monotonic() - self.started_at
        append(
            self.run_dir / "history.jsonl",
            [
                row(p.name, p.role, p.last_metrics, t)
                for p in self.procs
                if p.last_metrics and p.popen and p.popen.poll() is None
            ],
        )

    def shutdown(self) -> None:
        self._scrape_all()
        if self.cfg.run.history_every_s > 0:
            self._record_history()
        order = ["actor", "labeler", "learner", "replay", "router"]
        for role in order:
            group = [p for p in self.procs if p.role == role]
            for p in group:
                self._terminate(p)
            for p in group:
                try:
                    p.popen.wait(30)  # type: ignore[union-attr]
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in 30 s; killing it", p.name)
                    os.killpg(p.popen.pid, signal.SIGKILL)  # type: ignore[union-attr]
        self.redis.stop()
        for p in self.procs:
            if p.log_file:
                p.log_file.close()
            # a role that stopped cleanly wrote its metrics after its last work: the summary's figures
            if p.final_file is not None and p.final_file.exists():
                try:
                    p.last_metrics = parse_metrics(p.final_file.read_text())
                except (OSError, ValueError) as exc:
                    log.warning("cannot read %s: %s", p.final_file, exc)


SUMMARY = [
    ("actor", "sag_actor_transitions_total", "transitions published"),
    ("actor", "sag_actor_frame_pairs_total", "frame pairs pushed"),
    ("actor", "sag_actor_weight_version", "weight version in use"),
    ("replay", "sag_replay_inserts_total", "items inserted"),
    ("replay", "sag_replay_samples_total", "items sampled"),
    ("learner", "sag_learner_steps_total", "learner steps"),
    ("learner", "sag_learner_weight_version", "weight version published"),
    ("labeler", "sag_labeler_acked_total", "frame pairs acknowledged"),
    ("labeler", "sag_labeler_labels_total", "masks written"),
]


def summary(cluster: Cluster) -> str:
    rows = [f"{'role':<10} {'what':<28} {'value':>10}"]
    for p in cluster.procs:
        m = p.last_metrics
        for role, metric, what in SUMMARY:
            if role == p.role:
                rows.append(f"{p.name:<10} {what:<28} {total(m, metric):>10.0f}")
        bad = total(m, "sag_bad_messages_total")
        rows.append(f"{p.name:<10} {'bad messages / restarts':<28} {bad:>6.0f} / {p.restarts}")
    return "\n".join(rows)


def run(
    cfg: Config,
    config_path: str | None,
    sets: list[str],
    actors: int,
    labelers: int,
    duration: float,
    max_restarts: int,
    auth: bool = True,
) -> int:
    cluster = Cluster(cfg, config_path, sets, actors, labelers, max_restarts, auth)
    signal.signal(signal.SIGTERM, lambda *_: cluster.stop.set())
    signal.signal(signal.SIGINT, lambda *_: cluster.stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: cluster.scale_file.write_text(str(_actor_count(cluster) + 1)))
    signal.signal(signal.SIGUSR2, lambda *_: cluster.scale_file.write_text(str(max(0, _actor_count(cluster) - 1))))
    log.info(
        "run %s: outputs under %s; router tcp/127.0.0.1:%d; redis 127.0.0.1:%d",
        cfg.run.run_id,
        cluster.run_dir,
        cluster.router_port,
        cluster.redis.port,
    )
    try:
        cluster.start()
        cluster.supervise(duration)
    finally:
        cluster.shutdown()
    text = summary(cluster)
    (cluster.run_dir / "summary.txt").write_text(text + "\n")
    (cluster.run_dir / "summary.json").write_text(
        json.dumps({p.name: {"restarts": p.restarts, "metrics": p.last_metrics} for p in cluster.procs}, indent=1)
    )
    print("\n=== sag up: summary of run %s ===\n%s" % (cfg.run.run_id, text), flush=True)
    if cluster.failed:
        print(f"sag up: FAILED: {cluster.failed}", file=sys.stderr)
        return 1
    return 0


def _actor_count(cluster: Cluster) -> int:
    return sum(1 for p in cluster.procs if p.role == "actor" and not p.stopping)
