"""Start a worker script on real MPI ranks, as the tests do."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MPIEXEC = Path(sys.executable).parent / "mpiexec"
# A hang is the failure these tests guard against, so the timeout is generous and only a
# safety net: a healthy 2-rank worker finishes in a few seconds.
TIMEOUT_S = 120


def child_env() -> dict[str, str]:
    """This environment with the source tree importable (octosweep, envs, hydra_plugins)."""
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{path}" if path else str(ROOT)}


def mpirun(args: list[str], ranks: int = 2, abort_on_error: bool = True) -> subprocess.CompletedProcess:
    """Run ``python [-m mpi4py] args`` on ``ranks`` ranks from the repository root."""
    runner = ["-m", "mpi4py"] if abort_on_error else []
    return subprocess.run(
        [str(MPIEXEC), "-n", str(ranks), sys.executable, *runner, *args],
        cwd=ROOT,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
