"""``make smoke``: run every command that README.md and docs/*.md show, on a tiny budget.

The commands are read from the documents themselves, so an edit to a document is what gets
tested: every line of a fenced ```bash block is a command, and every ```python block is a
script. They run in order (a report reads the sweep a command before it wrote), in a scratch
copy of the checkout (its tracked files, with this checkout's .venv linked in), so that
nothing here is overwritten. The budget is shrunk where a command trains:

- ``python -m octosweep ...`` and ``python -m octosweep.worker ...`` get tiny-budget overrides
  appended (and 2 trials for a search);
- ``make sweep|repro|tune`` get them through the Makefile's ``ARGS``, and the benchmark
  targets ``BENCH_ARGS=--smoke`` (``python -m benchmarks.peer`` and ``benchmarks.tuners`` get
  ``--smoke``);
- placeholders are filled in: ``<run>`` with the first run directory that matches, and the
  example PostgreSQL URL with a real server started for the run (skipped, and said so,
  where Debian's postgresql is not installed);
- ``hydra/launcher=slurm`` commands go to a one-node SLURM started for the run
  (tests/slurm_cluster.py; skipped, and said so, where slurm-wlm and munge are not installed).

A command that cannot run here (it needs other machines) is listed in ``NOT_RUN`` with the
reason, which is printed; a new one must be added there, or the smoke fails. Ends with
``N passed, N failed, N skipped`` and exits non-zero if any failed.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("README.md", "docs/*.md")
# Every run trains for one cycle of two tiny batches and evaluates two episodes.
TINY = [
    "epochs=1",
    "protocol.n_cycles=1",
    "protocol.n_batches=2",
    "protocol.batch_size=16",
    "protocol.n_test_rollouts=2",
    "agent.hidden_size=16",
    "agent.buffer_size=5000",
    "task.eval_episodes=2",
]
# A search: two trials; a preset's seed grid: one seed.
TINY_SEARCH = ["hydra.sweeper.n_trials=2"]
TINY_GRID = {
    name: ["hydra.sweeper.params.seed=0"]
    for name in (
        "thesis_repro",
        "repro",
        "time_to_solve",
        "random_direction_counting",
        "collision_modes",
        "goal_curriculum",
    )
}
# Two of its six cells (every run evaluates four transfer targets), quoted for the shell and Hydra.
TINY_GRID["buildings_ablation"] = [
    "hydra.sweeper.params.seed=0",
    "\"hydra.sweeper.params.ablation='base,one_building'\"",
]
PG_EXAMPLE_URL = "postgresql+psycopg2://user@host/db"
# Commands shown but not run here: (pattern, reason).
NOT_RUN = [
    (r"^make test$", "the test suite: CI's step before this one"),
    (r"^make smoke$", "this command"),
    (r"^make test-slow$", "the slow learning checks: tens of minutes of training, no tiny budget"),
    (r"(^| )OCTOSWEEP_MPIEXEC_ARGS=|HYDRA_HOST_FILE=", "needs a host file of other machines reachable over ssh"),
    (
        r"^sbatch --array=",
        "queues an array of full-size workers on a cluster; the worker command it wraps runs on the lines "
        "around it, and tests/test_slurm.py submits real sbatch jobs to a one-node SLURM",
    ),
]
TIMEOUT_S = 900


@dataclass
class Command:
    """One command a document shows: where, and what it is."""

    source: str  # "README.md:14"
    text: str
    kind: str = "bash"  # bash | python


def extract(path: Path) -> list[Command]:
    """The commands of one markdown file: each line of a ```bash block (comments dropped,
    ``\\`` continuations joined) and each ```python block as one script."""
    commands: list[Command] = []
    lines = path.read_text().splitlines()
    name = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name
    i = 0
    while i < len(lines):
        fence = re.match(r"^```(\w+)\s*$", lines[i])
        if not fence:
            i += 1
            continue
        lang, start = fence.group(1), i + 1
        end = start
        while end < len(lines) and not lines[end].startswith("```"):
            end += 1
        body = lines[start:end]
        if lang == "python":
            commands.append(Command(f"{name}:{start + 1}", "\n".join(body), "python"))
        elif lang in ("bash", "sh", "shell"):
            pending, first = "", start
            for offset, line in enumerate(body):
                line = re.sub(r"(^|\s+)#\s.*$", "", line).rstrip()  # a comment after two spaces, or alone
                if not line and not pending:
                    continue
                if not pending:
                    first = start + offset
                if line.endswith("\\"):
                    pending += line[:-1].strip() + " "
                    continue
                commands.append(Command(f"{name}:{first + 1}", pending + line.strip()))
                pending = ""
        i = end + 1
    return commands


def all_commands(root: Path = ROOT) -> list[Command]:
    files = [root / "README.md", *sorted(p for p in (root / "docs").glob("*.md"))]
    return [c for f in files if f.exists() for c in extract(f)]


def not_run_reason(command: Command) -> str | None:
    for pattern, reason in NOT_RUN:
        if command.kind == "bash" and re.search(pattern, command.text):
            return reason
    return None


def shrink(text: str) -> str:
    """The command with a tiny budget: overrides for the app, ARGS for the make targets."""
    words = shlex.split(text)
    if words[:1] == ["make"] and len(words) > 1:
        target = words[1]
        if target in ("bench", "bench-learn", "bench-peer"):
            return f"{text} BENCH_ARGS=--smoke"
        if target in ("sweep", "repro", "tune"):
            extra = [*TINY, *(TINY_SEARCH if target == "tune" else []), *TINY_GRID.get(target, [])]
            return f"{text} ARGS={shlex.quote(' '.join(extra))}"
        return text
    if words[1:2] == ["-m"] and words[2:3] in (["benchmarks.peer"], ["benchmarks.tuners"]) and "--smoke" not in words:
        return f"{text} --smoke"
    # A worker (octosweep.worker) takes the app's overrides.
    if "-m" in words and {"octosweep", "octosweep.worker"} & set(words) and "--help" not in words:
        search = any(w.startswith("+search=") or w == "hydra/sweeper=optuna" for w in words)
        grid = [o for w in words if w.startswith("+experiment=") for o in TINY_GRID.get(w.split("=", 1)[1], [])]
        # Before a shell operator that follows the command (`app ... || handle-the-exit-code`).
        operator = re.search(r"\s(\|\||&&|;)\s", text)
        head, rest = (text[: operator.start()], text[operator.start() :]) if operator else (text, "")
        return " ".join([head, *TINY, *(TINY_SEARCH if search else []), *grid]) + rest
    return text


def fill_placeholders(text: str, cwd: Path, postgres_url: str | None) -> str | None:
    """``<run>`` -> the first matching run directory; the example database URL -> a live
    one. None when a placeholder has nothing to stand for."""
    for match in re.finditer(r"([^\s='\"]*)<run>", text):  # a quoted value's quote is not the path's
        found = sorted(glob.glob(str(cwd / (match.group(1) + "*"))))
        found = [f for f in found if Path(f, "config.yaml").exists()]
        if not found:
            return None
        text = text.replace(match.group(0), str(Path(found[0]).relative_to(cwd)))
    if PG_EXAMPLE_URL in text:
        if postgres_url is None:
            return None
        text = text.replace(PG_EXAMPLE_URL, postgres_url)
    return text


@contextmanager
def scratch_copy() -> Iterator[Path]:
    """The checkout's tracked files (timestamps kept, so make sees .venv as up to date) in a
    temporary directory, with .venv linked in."""
    files = (
        subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            capture_output=True,
            check=True,
        )
        .stdout.decode()
        .split("\0")
    )
    with tempfile.TemporaryDirectory(prefix="octosweep-smoke-") as tmp:
        copy = Path(tmp)
        for name in filter(None, files):
            source = ROOT / name
            if source.is_file():
                (copy / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, copy / name)
        (copy / ".venv").symlink_to(ROOT / ".venv")
        yield copy


@contextmanager
def maybe_postgres() -> Iterator[str | None]:
    """A live PostgreSQL URL for the documents' example, or None without the server."""
    sys.path.insert(0, str(ROOT / "tests"))
    from pg_server import BIN_DIRS, postgres_server

    if not BIN_DIRS:
        yield None
        return
    with postgres_server() as url:
        yield url


@contextmanager
def maybe_slurm() -> Iterator[bool]:
    """A one-node SLURM for the documents' ``hydra/launcher=slurm`` commands (SLURM_CONF set
    while it runs); False without the packages."""
    sys.path.insert(0, str(ROOT / "tests"))
    from slurm_cluster import missing_programs, slurm_cluster

    if missing_programs():
        yield False
        return
    with slurm_cluster():
        yield True


def needs_slurm(command: Command) -> bool:
    return command.kind == "bash" and re.search(r"hydra/launcher=slurm(\s|$)", command.text) is not None


def run(command: Command, cwd: Path, postgres: str | None, slurm: bool = False) -> tuple[str, str]:
    """(status, detail): status is passed, failed or skipped."""
    reason = not_run_reason(command)
    if reason:
        return "skipped", reason
    if needs_slurm(command) and not slurm:
        return "skipped", "needs SLURM: apt-get install slurm-wlm munge for a one-node cluster here"
    if command.kind == "python":
        argv = [str(cwd / ".venv" / "bin" / "python"), "-c", command.text]
        shown = "python block"
    else:
        text = fill_placeholders(shrink(command.text), cwd, postgres)
        if text is None:
            return "skipped", "a placeholder has nothing to stand for here (no such run, or no PostgreSQL server)"
        argv, shown = ["bash", "-c", text], text
    print(f"--- {command.source}: {shown}", flush=True)
    start = time.monotonic()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HYDRA_FULL_ERROR")}
    try:
        proc = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return "failed", f"no end after {TIMEOUT_S} s"
    seconds = time.monotonic() - start
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-25:])
        return "failed", f"exit {proc.returncode} after {seconds:.0f} s:\n{tail}"
    return "passed", f"{seconds:.0f} s"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make smoke", description=__doc__.splitlines()[0])
    parser.add_argument("--list", action="store_true", help="print the commands and how each would run, run none")
    parser.add_argument(
        "--only", metavar="FILE", help="only the commands of this document (e.g. docs/cluster.md), in its order"
    )
    args = parser.parse_args(argv)
    commands = [c for c in all_commands() if args.only is None or c.source.rpartition(":")[0] == args.only]
    if not commands:
        parser.error(f"no commands in {args.only}")
    if args.list:
        for c in commands:
            print(
                f"{c.source}: "
                f"{not_run_reason(c) and 'NOT RUN' or shrink(c.text) if c.kind == 'bash' else 'python block'}"
            )
        return 0
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    start = time.monotonic()
    with ExitStack() as stack:
        cwd = stack.enter_context(scratch_copy())
        postgres = stack.enter_context(maybe_postgres())
        slurm = stack.enter_context(maybe_slurm()) if any(map(needs_slurm, commands)) else False
        for command in commands:
            status, detail = run(command, cwd, postgres, slurm)
            counts[status] += 1
            print(f"{status.upper()} {command.source}: {command.text.splitlines()[0]} ({detail})", flush=True)
    print(f"doc commands: {len(commands)} in {time.monotonic() - start:.0f} s")
    print(f"{counts['passed']} passed, {counts['failed']} failed, {counts['skipped']} skipped")
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
