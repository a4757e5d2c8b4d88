"""Shared fixtures: running the training app as a user would, on tiny configs."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# A run that finishes in seconds: RandomDirection, 2 cycles of 2 batches per epoch, small nets.
TINY = [
    "task=random_direction",
    "protocol.n_cycles=2",
    "protocol.n_batches=2",
    "protocol.batch_size=16",
    "protocol.n_test_rollouts=4",
    "agent.hidden_size=16",
    "agent.buffer_size=2000",
    "task.eval_episodes=3",
]


def app_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def run_app(*overrides: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m octosweep OVERRIDES`` in the project root; output captured as text."""
    proc = subprocess.run(
        [sys.executable, "-m", "octosweep", *overrides],
        cwd=ROOT,
        env=app_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"app failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(autouse=True, scope="session")
def tree_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Trees built from point clouds go to a cache of the test session, not the user's."""
    path = tmp_path_factory.mktemp("tree-cache")
    os.environ["OCTOSWEEP_CACHE_DIR"] = str(path)
    return path


@pytest.fixture
def tiny() -> list[str]:
    return list(TINY)


def run_command(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``python -m octosweep ARGS`` in this process, Hydra's parsing of the command line
    included; returns its exit code and what it wrote to stderr. For commands that stop at
    an error: the one line is checked without a process start."""
    from hydra.core.global_hydra import GlobalHydra

    from octosweep.__main__ import cli

    argv, sys.argv = sys.argv, ["octosweep", *args]
    # Hydra's job logging binds handlers to this test's captured streams, closed after it: a
    # later test's log line would print logging's own traceback ("--- Logging error ---").
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    code = 0
    try:
        cli()
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    finally:
        sys.argv = argv
        GlobalHydra.instance().clear()
        root.handlers[:], root.level = handlers, level
    return code, capsys.readouterr().err


def run_job(run_dir: Path, *overrides: str) -> float | None:
    """``python -m octosweep OVERRIDES`` in this process, as Hydra would run the job in
    ``run_dir``: a real composed config and HydraConfig, without a process start (seconds
    saved per test). For what needs a process (exit codes, MPI, signals), use run_app."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from octosweep.app import train_app
    from octosweep.config import CONF_DIR, register_schema

    register_schema()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["progress_bar=false", *overrides], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(run_dir)
        cfg.hydra.job.override_dirname = "in-process"
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return train_app(cfg)


def write_bt(tree, path: Path) -> Path:
    """``tree`` as a .bt file at ``path``, written from a copy of it: ``writeBinary`` prunes
    and rounds the tree it is called on, and the trees ``envs.resolve_map`` returns are
    cached and shared by every test of the session."""
    import octomap

    ot = path.with_suffix(".copy.ot")
    assert tree.write(str(ot).encode())
    copy = octomap.OcTree.read(str(ot).encode())
    assert copy.writeBinary(str(path).encode())
    ot.unlink()
    return path


def bt_bytes(tree, tmp_path: Path) -> bytes:
    """The .bt file of ``tree`` (a copy of it: see write_bt)."""
    return write_bt(tree, tmp_path / "tree.bt").read_bytes()


CHROMIUM = Path("/usr/bin/chromium")


def chromium_probe(page: Path, probe_id: str, tmp_path: Path, *flags: str, budget_ms: int = 5000) -> object:
    """Open ``page`` in headless Chromium and return the JSON that a script on it wrote into
    ``<pre id="probe_id">``. The flags keep Chromium off this machine's closed network."""
    profile = tmp_path / "chromium-profile"
    result = subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}", *flags, "--dump-dom", page.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    shutil.rmtree(profile, ignore_errors=True)
    match = re.search(rf'<pre id="{probe_id}">(.*?)</pre>', result.stdout)
    assert match, f"no probe output; chromium stderr: {result.stderr[-500:]}"
    return json.loads(match.group(1).replace("&quot;", '"'))
