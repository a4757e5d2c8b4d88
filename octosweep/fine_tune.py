"""Fine-tuning: a run that starts from another run's trained policy (``init_from=<run dir>``).

The source is a finished run (it has ``result.json``); the new run starts with the networks,
target networks and observation normaliser of the source's final checkpoint (and SAC's
entropy coefficient), and with everything else of its own: fresh optimisers at its own
learning rates, an empty replay buffer, its seed's generators, counters at zero, its own
task. That is how a policy trained on generated buildings is fine-tuned on a user's scan.
The run's identity holds the source's fingerprint and its updates (:func:`source_values`),
so a source trained again, or trained further, makes the fine-tuned run another run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from octosweep.checkpoint import read_checkpoint
from octosweep.rundir import RunDir
from octosweep.training_state import load_normalizer_state, load_policy_state

# The identity's keys for the source: its fingerprint and the updates its policy trained.
SOURCE_KEYS = ("init_from.fingerprint", "init_from.updates")


def source_run(path: str | Path) -> RunDir:
    """The finished run at ``path``; a one-line ``ValueError`` where there is none."""
    run_dir = RunDir(path)
    if not (run_dir.path / "config.yaml").exists():
        raise ValueError(f"init_from: {path} is not a run directory (no config.yaml)")
    if run_dir.result() is None:
        raise ValueError(f"init_from: {path} has not finished (no result.json); fine-tune from a finished run")
    if not run_dir.checkpoint.exists():
        raise ValueError(f"init_from: {path} has no checkpoint to start from")
    return run_dir


def source_values(path: str | Path) -> dict[str, Any]:
    """What of the source run a fine-tuned run's identity holds (:data:`SOURCE_KEYS`)."""
    run_dir = source_run(path)
    identity_file = run_dir.path / "identity.json"
    fingerprint = json.loads(identity_file.read_text())["fingerprint"] if identity_file.exists() else None
    result = run_dir.result() or {}
    return dict(zip(SOURCE_KEYS, (fingerprint, result.get("updates")), strict=True))


def start_from(trainer: Any, path: str | Path) -> None:
    """Load the source run's policy and normaliser into ``trainer`` (an
    ``octosweep.trainer.Trainer``); a one-line ``ValueError`` where they do not fit it (another
    agent, other network sizes, another observation)."""
    state = read_checkpoint(source_run(path).checkpoint)
    try:
        load_policy_state(trainer.agent, state)
        load_normalizer_state(trainer.normalizer, state["normalizer"])
    except (ValueError, KeyError, RuntimeError) as error:
        # torch's size mismatches come as a header line and one line per tensor.
        lines = [line.strip() for line in str(error).splitlines() if line.strip()] or [type(error).__name__]
        reason = "; ".join(lines[:2])
        raise ValueError(f"init_from: the policy of {path} does not fit this run's agent ({reason})") from None
