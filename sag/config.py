"""One configuration for every role: YAML file, then environment, then flags.

The effective configuration is a tree of frozen dataclasses (:class:`Config`).
Each role package owns its section's dataclass (``sag.sections.actor.ActorConfig``,
``sag.sections.replay.ReplayConfig`` ...); this module owns the shared sections and
the machinery:

1. defaults from the dataclasses;
2. a YAML file (``--config FILE``), whose keys must exist (an unknown key or a
   wrong type is a :class:`ConfigError` naming the key);
3. environment variables ``SAG_<SECTION>_<FIELD>`` (for containers), e.g.
   ``SAG_BUS_CONNECT=tcp/router:7447`` or ``SAG_ACTOR_EPSILON_MIN=0.05``;
4. flags: ``--set section.field=value`` (repeatable) and the role's own flags.

Values from the environment and ``--set`` are parsed as YAML scalars
(``true``, ``3``, ``0.5``, ``[1, 2]``) and then type-checked like the file.
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import yaml


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


@dataclass(frozen=True)
class RunConfig:
    """Where a run lives.

    Attributes:
        run_id: the run's name; key expressions live under ``sag/<run_id>/`` and
            outputs under ``<runs_dir>/<run_id>/``.
        runs_dir: folder holding every run's outputs.
        seed: base seed; each role derives its own from it (actor i: seed + 1000 i).
        log_level: Python logging level name for every role.
        history_every_s: seconds between two lines of ``runs/<id>/history.jsonl`` written by
            ``sag up`` (0 = none); ``sag history plot`` draws it.
    """

    run_id: str = "demo"
    runs_dir: str = "runs"
    seed: int = 0
    log_level: str = "INFO"
    history_every_s: float = 30.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.history_every_s) and self.history_every_s >= 0):
            raise ConfigError(f"run.history_every_s must be >= 0, got {self.history_every_s}")

    @property
    def run_dir(self) -> Path:
        return Path(self.runs_dir) / self.run_id


@dataclass(frozen=True)
class BusConfig:
    """The Zenoh transport.

    Attributes:
        mode: ``client`` (connect to a router) or ``peer``.
        connect: router endpoints the roles connect to (Zenoh locators).
        listen: endpoints ``sag router`` listens on.
        user: user name for Zenoh's user/password authentication ("" = none).
        password: password for that user ("" = none); prefer SAG_BUS_PASSWORD.
        request_timeout_s: default timeout of a query (sample request, weights fetch).
        connect_retry_s: how long a role keeps retrying to reach the router at start.
        shared_memory: Zenoh's shared-memory transport between processes of one host (off:
            each session that sends a message of 3 KB or more maps a 16 MiB pool that the router
            keeps mapped after the session is gone, so every role restart grew the router by
            ~20 MB; see BENCHMARKS.md, "Fourth 20-minute soak").
        drop_fragments_wait_s: how long a message sent with DROP congestion control (the pushed
            weight chunks) and cut into fragments may wait for room in a full queue before it
            is dropped (Zenoh's default: 0.05 s).
        drop_wait_s: how long a message sent with DROP congestion control waits for room in a
            full queue before it is dropped when it is not cut into fragments, or for its first
            fragment (Zenoh's default: 0.001 s, which lost a pushed 1 MiB weight chunk in some
            rounds; BENCHMARKS.md, "Chunks checksummed as they are pushed").
    """

    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    user: str = ""
    password: str = ""
    request_timeout_s: float = 5.0
    connect_retry_s: float = 60.0
    shared_memory: bool = False
    drop_fragments_wait_s: float = 1.0
    drop_wait_s: float = 0.02

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer"):
            raise ConfigError(f"bus.mode must be 'client' or 'peer', got {self.mode!r}")
        if not (isinstance(self.drop_fragments_wait_s, (int, float)) and 0 <= self.drop_fragments_wait_s <= 60):
            raise ConfigError(f"bus.drop_fragments_wait_s must be 0-60 s, got {self.drop_fragments_wait_s!r}")
        if not (
            isinstance(self.drop_wait_s, (int, float))
            and not isinstance(self.drop_wait_s, bool)
            and 0 <= self.drop_wait_s <= 60
        ):
            raise ConfigError(f"bus.drop_wait_s must be 0-60 s, got {self.drop_wait_s!r}")


@dataclass(frozen=True)
class RedisConfig:
    """The Redis stream of frame pairs.

    Attributes:
        host: Redis host.
        port: Redis port (``sag up`` picks a free one and sets it for every role).
        password: Redis password ("" = none); prefer SAG_REDIS_PASSWORD.
        username: Redis ACL user ("" = default user).
        stream: stream key holding the frame pairs (prefixed with the run id).
        group: consumer group of the labelers.
        max_len: the most entries the stream may hold; producers wait when it is full
            (only acknowledged entries are ever trimmed).
        connect_timeout_s: socket timeout for connects and commands.
    """

    host: str = "127.0.0.1"
    port: int = 6379
    password: str = ""
    username: str = ""
    stream: str = "framepairs"
    group: str = "labelers"
    max_len: int = 2000
    connect_timeout_s: float = 5.0


@dataclass(frozen=True)
class MetricsConfig:
    """Prometheus endpoints.

    Attributes:
        host: address every role's metrics server binds to (localhost by default).
        port: the role's port; 0 = the role's default (router 9100, replay 9101,
            learner 9102, labeler 9103, actor i: 9110 + i).
        enabled: serve metrics at all.
        final_file: where the role writes its metrics (Prometheus text) as it stops, after
            its last work ("" = nowhere); ``sag up`` sets one per process for its summary.
    """

    host: str = "127.0.0.1"
    port: int = 0
    enabled: bool = True
    final_file: str = ""


def _section_types() -> dict[str, type]:
    # Imported here: role packages import sag.* and must not be imported by sag at import time.
    from sag.sections.actor import ActorConfig
    from sag.sections.env import EnvConfig
    from sag.sections.labeler import LabelerConfig
    from sag.sections.learner import LearnerConfig
    from sag.sections.replay import ReplayConfig
    from sag.netconfig import NetConfig

    return {
        "run": RunConfig,
        "bus": BusConfig,
        "redis": RedisConfig,
        "metrics": MetricsConfig,
        "env": EnvConfig,
        "net": NetConfig,
        "actor": ActorConfig,
        "replay": ReplayConfig,
        "learner": LearnerConfig,
        "labeler": LabelerConfig,
    }


@dataclass(frozen=True)
class Config:
    """The whole effective configuration: one section per concern.

    Attributes:
        sections: section name -> frozen dataclass instance (see ``sag config show``).
    """

    sections: Mapping[str, Any] = field(default_factory=dict)

    def __getattr__(self, name: str) -> Any:
        try:
            return self.sections[name]
        except KeyError:
            raise AttributeError(name) from None

    def with_section(self, name: str, **changes: Any) -> "Config":
        """Return a copy with fields of one section replaced (type-checked)."""
        current = self.sections[name]
        merged = _from_mapping(type(current), {**to_dict(current), **changes}, name)
        out = {**self.sections, name: merged}
        if name == "env" and "net" in out:  # the network follows the scene (SCENE_FIELDS)
            out["net"] = replace(out["net"], num_rotations=merged.num_rotations, heightmap_size=merged.heightmap_size)
        return Config(out)

    def to_dict(self) -> dict[str, Any]:
        return {k: to_dict(v) for k, v in self.sections.items()}


def to_dict(obj: Any) -> Any:
    """Turn a dataclass tree into plain dicts, lists and scalars."""
    if is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in fields(obj) if f.init}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def _check_scalar(tp: Any, value: Any, key: str) -> Any:
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
    raise ConfigError(f"{key}: expected {getattr(tp, '__name__', tp)}, got {value!r}")


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(arg, value, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{key}: {value!r} matches none of {args}")
    if origin is typing.Literal:
        if value in args:
            return value
        raise ConfigError(f"{key}: expected one of {args}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        item_tp = args[0] if args else Any
        return tuple(_coerce(item_tp, v, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return dict(value)
    if isinstance(tp, type) and is_dataclass(tp):
        if is_dataclass(value):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return _from_mapping(tp, value, key)
    return _check_scalar(tp, value, key)


def _from_mapping(cls: type, data: Mapping[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"unknown key {prefix}.{unknown[0]} (known: {', '.join(sorted(known))})")
    kwargs = {name: _coerce(hints[name], value, f"{prefix}.{name}") for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix}: {exc}") from exc


def _set_path(tree: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{dotted}: {part} is not a section")
    node[parts[-1]] = value


def _parse_scalar(text: str) -> Any:
    try:
        return yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text


def _env_overrides(environ: Mapping[str, str], sections: dict[str, type]) -> list[tuple[str, Any]]:
    out = []
    for name, value in environ.items():
        if not name.startswith("SAG_") or name in ("SAG_CONFIG_FILE", "SAG_SETS"):
            continue
        rest = name[4:].lower()
        for section, cls in sections.items():
            if rest.startswith(section + "_"):
                fname = rest[len(section) + 1 :]
                if fname in {f.name for f in fields(cls)}:
                    out.append((f"{section}.{fname}", _parse_scalar(value)))
                else:
                    raise ConfigError(f"environment variable {name}: unknown key {section}.{fname}")
                break
    return out


def load_config(
    path: str | os.PathLike | None = None,
    sets: tuple[str, ...] | list[str] = (),
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Build the effective configuration (defaults < file < environment < ``--set``).

    Raises:
        ConfigError: naming the first unknown key or badly typed value.
    """
    sections = _section_types()
    environ = os.environ if environ is None else environ
    tree: dict[str, Any] = {}
    path = path or environ.get("SAG_CONFIG_FILE") or None
    # SAG_SETS: newline-separated --set items (how `sag up` hands its own --set to every role)
    sets = [s for s in environ.get("SAG_SETS", "").splitlines() if s.strip()] + list(sets)
    if path:
        text = Path(path).read_text()
        try:
            loaded = yaml.safe_load(text) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: the top level must be a mapping of sections")
        tree = loaded
    unknown = sorted(set(tree) - set(sections))
    if unknown:
        raise ConfigError(f"unknown section {unknown[0]!r} (known: {', '.join(sections)})")
    for dotted, value in _env_overrides(environ, sections):
        _set_path(tree, dotted, value)
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"--set expects section.field=value, got {item!r}")
        dotted, value = item.split("=", 1)
        if dotted.split(".")[0] not in sections:
            raise ConfigError(f"--set {item}: unknown section {dotted.split('.')[0]!r}")
        _set_path(tree, dotted.strip(), _parse_scalar(value))
    built = {}
    for name, cls in sections.items():
        data = tree.get(name) or {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"section {name}: expected a mapping, got {data!r}")
        built[name] = _from_mapping(cls, data, name)
    for key, owner in SCENE_FIELDS.items():
        # a file written before the network followed the scene may repeat the value; another is refused
        if key in (tree.get("net") or {}) and getattr(built["net"], key) != getattr(built["env"], key):
            raise ConfigError(f"net.{key} follows the scene's {owner}: set that one instead")
    built["net"] = replace(
        built["net"], num_rotations=built["env"].num_rotations, heightmap_size=built["env"].heightmap_size
    )
    return Config(built)


#: the network's fields that the scene owns (one value each: the loader copies them into ``net``)
SCENE_FIELDS = {
    "num_rotations": "env.num_rotations",
    "heightmap_size": "env.heightmap_resolution (the workspace's pixels per side)",
}


SECRET_FIELDS = ("password",)


def dump_yaml(cfg: Config, redact: bool = True) -> str:
    """The effective configuration as YAML (what ``sag config show`` prints); secrets redacted."""
    tree = cfg.to_dict()
    for key in SCENE_FIELDS:  # the scene's, derived: the file loads back as it is
        tree.get("net", {}).pop(key, None)
    if redact:
        for section in tree.values():
            for k in SECRET_FIELDS:
                if isinstance(section, dict) and section.get(k):
                    section[k] = "<redacted>"
    return yaml.safe_dump(tree, sort_keys=False)


__all__ = [
    "BusConfig",
    "Config",
    "ConfigError",
    "MetricsConfig",
    "RedisConfig",
    "RunConfig",
    "dump_yaml",
    "load_config",
    "replace",
    "to_dict",
    "dataclasses",
]
