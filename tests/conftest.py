"""Shared fixtures: configs composed from conf/, outputs in a per-session temp directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from fusionlab.cli import CONFIG_DIR

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def session_outputs(tmp_path_factory) -> Path:
    """One output root for the whole session, so the smoke data and model caches are shared."""
    root = tmp_path_factory.getbasetemp().parent / "fusionlab-test-outputs"
    root.mkdir(parents=True, exist_ok=True)
    return root


@pytest.fixture
def compose_cfg(session_outputs, monkeypatch):
    """compose_cfg(*overrides) -> DictConfig with outputs under the session's temp root."""
    monkeypatch.setenv("FUSIONLAB_OUTPUT", str(session_outputs))

    def _compose(*overrides: str):
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            return compose(config_name="config", overrides=list(overrides))

    return _compose


def run_cli(args: list[str], outputs: Path, module: str = "fusionlab", timeout: int = 600,
            check: bool = True, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m <module> args`` in a subprocess with outputs under ``outputs`` (``env`` adds
    variables, such as a PYTHONPATH)."""
    env = {**os.environ, "FUSIONLAB_OUTPUT": str(outputs), "OMP_NUM_THREADS": "1", **(env or {})}
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{module} {args} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc
