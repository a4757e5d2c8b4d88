"""Which code and which libraries made a result: the git commit and the package versions.

Read here once for the app (``result.json``, the run identity), the results pages and the
benchmarks. Torch-free and quick: it asks git and the installed packages' metadata only.
"""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path

OCTOSWEEP_ROOT = Path(__file__).resolve().parent.parent
# What a run's result depends on: edits elsewhere (docs, tests, analysis) leave it clean.
CODE_PATHS = ("envs", "octosweep", "conf", "hydra_plugins", "pyproject.toml")
# The packages whose versions result.json records.
RECORDED_PACKAGES = (
    "octosweep",
    "torch",
    "stable_baselines3",
    "sb3_contrib",
    "gymnasium",
    "octomap-python",
    "hydra-core",
    "optuna",
    "numpy",
    "mpi4py",
)
# The packages whose versions change the numbers a run computes: a run's identity holds them.
NUMERIC_PACKAGES = ("torch", "stable_baselines3", "sb3_contrib")


@functools.cache
def source_commit(root: Path = OCTOSWEEP_ROOT) -> str | None:
    """The git commit of the checkout at ``root`` (octosweep's own), "-dirty" when the code
    or configs that a run uses (CODE_PATHS, untracked files included) differ from it; None
    outside a git checkout. Cached: the code that runs is the code at the process's start."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, check=True, timeout=30
        ).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", *CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def versions(names: tuple[str, ...] = RECORDED_PACKAGES) -> dict[str, str]:
    """The installed version of each package of ``names`` (those not installed left out)."""
    found = {}
    for name in names:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return found
