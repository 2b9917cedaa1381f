"""Shared bits: the environment configuration, seeds and worker globals."""

from __future__ import annotations

import os
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "deploy" / "configs" / "cpu.yaml"
TESTCASES = REPO / "actors" / "testcases"

_WORKER: dict[str, Any] = {}


def env_config(config: str | None, sets: list[str] | tuple[str, ...] = (), **changes: Any):
    """The ``env`` section of ``config`` (default deploy/configs/cpu.yaml) with ``changes``."""
    from sag.config import load_config

    cfg = load_config(config or str(DEFAULT_CONFIG), list(sets), environ={}).env
    return replace(cfg, **changes) if changes else cfg


def env_dict(cfg) -> dict[str, Any]:
    return asdict(cfg)


def init_worker(policy_spec: dict | None, env_cfg: dict) -> None:
    """Pool initializer: build the policy once per process (one torch thread)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    from sag.sections.env import EnvConfig

    from lab.evaluation.policies import PolicySpec, build

    _WORKER["env_cfg"] = EnvConfig(**env_cfg)
    _WORKER["policy"] = build(PolicySpec(**policy_spec), _WORKER["env_cfg"]) if policy_spec else None


def worker() -> dict[str, Any]:
    return _WORKER
