"""The configuration: file < environment < --set; clear errors naming the key."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sag.config import ConfigError, dump_yaml, load_config


def test_defaults_file_env_and_set_in_that_order(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("actor:\n  epsilon_min: 0.2\n  policy: random\nbus:\n  request_timeout_s: 3\n")
    env = {"SAG_ACTOR_EPSILON_MIN": "0.3", "SAG_BUS_CONNECT": "[tcp/10.1.2.3:7447]"}
    cfg = load_config(f, ["actor.epsilon_min=0.4"], environ=env)
    assert cfg.actor.epsilon_min == 0.4  # --set beats the environment
    assert cfg.actor.policy == "random"  # from the file
    assert cfg.bus.request_timeout_s == 3.0  # int accepted for a float
    assert cfg.bus.connect == ("tcp/10.1.2.3:7447",)
    assert load_config(f, environ=env).actor.epsilon_min == 0.3  # env beats the file


@pytest.mark.parametrize(
    "text,needle",
    [
        ("actor:\n  epsilon_mni: 0.2\n", "actor.epsilon_mni"),
        ("actr:\n  x: 1\n", "actr"),
        ("actor:\n  max_steps: lots\n", "actor.max_steps"),
        ("actor:\n  frame_pairs: 3\n", "actor.frame_pairs"),
        ("replay:\n  tables:\n    - {name: push, alpha: -1}\n", "alpha"),
        ("actor:\n  policy: clever\n", "actor.policy"),
    ],
)
def test_errors_name_the_key(tmp_path, text, needle):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        load_config(f, environ={})


def test_unknown_environment_key_is_an_error():
    with pytest.raises(ConfigError, match="SAG_ACTOR_NOPE"):
        load_config(environ={"SAG_ACTOR_NOPE": "1"})


def test_secrets_are_redacted_in_show():
    cfg = load_config(sets=["redis.password=hunter2"], environ={})
    assert "hunter2" not in dump_yaml(cfg) and "<redacted>" in dump_yaml(cfg)


def test_cli_help_and_config_show():
    out = subprocess.run([sys.executable, "-m", "sag.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "replay" in out.stdout and "bench" in out.stdout
    out = subprocess.run(
        [sys.executable, "-m", "sag.cli", "config", "show", "--set", "actor.index=3"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "index: 3" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "sag.cli", "config", "show", "--set", "actor.bogus=1"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "actor.bogus" in bad.stderr


def test_router_and_replay_do_not_import_torch():
    """torch and its CUDA libraries cost hundreds of MB of RSS per process: the roles that do not
    train or act (router, replay) must parse the configuration without importing them."""
    from pathlib import Path

    code = (
        "import sys\n"
        "from sag.cli_common import resolve, role_parser\n"
        "import sag.router, replay.main, replay.server, sag.replay_client\n"
        "resolve(role_parser('x', 'y').parse_args([]))\n"
        "bad = [m for m in ('torch', 'torchvision', 'pybullet', 'cv2') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


def test_the_network_follows_the_scenes_rotations_and_heightmap_size():
    """One value each: net.num_rotations / net.heightmap_size are the env's, never set twice."""
    from sag.config import ConfigError, load_config

    cfg = load_config(sets=["env.num_rotations=8", "env.heightmap_resolution=0.004"], environ={})
    assert (
        (cfg.net.num_rotations, cfg.net.heightmap_size) == (8, 112) == (cfg.env.num_rotations, cfg.env.heightmap_size)
    )
    again = cfg.with_section("env", num_rotations=4)
    assert again.net.num_rotations == 4
    for key in ("num_rotations", "heightmap_size"):
        with pytest.raises(ConfigError, match=f"net.{key} follows the scene"):
            load_config(sets=[f"net.{key}=8"], environ={})
    # an old run's config.yaml that repeats the scene's values still loads
    assert load_config(sets=["net.num_rotations=16", "net.heightmap_size=224"], environ={}).net.num_rotations == 16
    with pytest.raises(ConfigError, match="num_rotations must be >= 1"):
        load_config(sets=["env.num_rotations=0"], environ={})


def test_what_config_show_prints_loads_back_as_the_same_configuration(tmp_path):
    """`sag config show > f.yaml; sag up --config f.yaml`: the derived fields are left out."""
    cfg = load_config("deploy/configs/cpu.yaml", ["env.num_rotations=8"], environ={})
    path = tmp_path / "shown.yaml"
    path.write_text(dump_yaml(cfg, redact=False))
    assert load_config(path, environ={}).to_dict() == cfg.to_dict()
