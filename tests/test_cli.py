"""Every entry point answers --help; settings precedence; set-up is idempotent."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from deploy.settings import DeploySettings
from tests.conftest import ROOT

ENTRY_POINTS = [
    "sim_robot",
    "recorder",
    "trainer",
    "services.policy_server",
    "services.supervisor",
    "services.teleop",
    "deploy",
]


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_help(module):
    out = subprocess.run(
        [sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "Usage" in out.stdout


@pytest.mark.parametrize(
    "command",
    [
        ("recorder", "convert"),
        ("recorder", "relayout"),
        ("recorder", "plot"),
        ("trainer", "train"),
        ("trainer", "export"),
        ("trainer", "chain"),
    ],
)
def test_subcommand_help(command):
    out = subprocess.run(
        [sys.executable, "-m", *command, "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "Usage" in out.stdout and "--out" in out.stdout


def test_settings_precedence(tmp_path, monkeypatch):
    cfg = tmp_path / "deploy.toml"
    cfg.write_text(
        'robot_id = "from-file"\nport = 9001\n[zenoh]\nconnect = ["tcp/10.0.0.1:7447"]\n'
    )
    s = DeploySettings.load(cfg)
    assert (s.robot_id, s.port, s.zenoh.connect) == ("from-file", 9001, ["tcp/10.0.0.1:7447"])
    monkeypatch.setenv("PNR_DEPLOY_PORT", "9002")
    monkeypatch.setenv("PNR_DEPLOY_ZENOH__MODE", "client")
    s = DeploySettings.load(cfg)
    assert (s.robot_id, s.port, s.zenoh.mode) == ("from-file", 9002, "client")
    s = DeploySettings.load(cfg, port=9003, zenoh={"connect": ["tcp/127.0.0.1:1"]})
    assert s.port == 9003 and s.zenoh.connect == ["tcp/127.0.0.1:1"] and s.zenoh.mode == "client"
    as_json = tmp_path / "deploy.json"  # any other suffix is JSON
    as_json.write_text('{"router_id": "r-json", "zenoh": {"listen": ["tcp/0.0.0.0:7448"]}}')
    s = DeploySettings.load(as_json, zenoh={"connect": ["tcp/127.0.0.1:1"]})
    assert (s.router_id, s.zenoh.listen) == ("r-json", ["tcp/0.0.0.0:7448"])
    assert s.zenoh.connect == ["tcp/127.0.0.1:1"] and s.port == 9002  # the env still counts
    with pytest.raises(ValueError):
        DeploySettings.load(None, robot_id="bad/id")
    with pytest.raises(FileNotFoundError):
        DeploySettings.load(tmp_path / "nope.toml")


def test_setup_twice_installs_nothing():
    out = subprocess.run([str(ROOT / "pnr"), "setup"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "installing" not in out.stderr and "bootstrapping" not in out.stderr
    assert "environment ready" in out.stderr


def test_setup_installed_bytecode_for_the_heavy_imports():
    """With PYTHONDONTWRITEBYTECODE set, Python never caches bytecode itself, so without
    `uv sync --compile-bytecode` every process compiles torch and lerobot from source
    (benchmarks/bench_imports: about 17 s of CPU a process on 2 cores)."""
    import importlib.util

    import lerobot.policies.act.modeling_act as act
    import torch

    for module in (torch, act):
        cached = Path(importlib.util.cache_from_source(module.__file__))
        assert cached.is_file(), f"{module.__name__}: no bytecode at {cached}"
