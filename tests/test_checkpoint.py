"""Checkpoints: a trainer resumed from a saved epoch is the trainer that saved it (networks,
optimizer states, entropy coefficient, normaliser, counters, replay buffer, generators), for
every agent; and a checkpoint is input: a truncated, corrupted or tampered file is a
one-line error naming it, or, when asked for, the run goes back to the set before."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch as th
from conftest import TINY, run_app, run_job
from test_resume import signal_after_rollouts

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.rundir import CheckpointError, RunDir
from octosweep.trainer import Trainer


def assert_same(a: Any, b: Any, where: str = "state") -> None:
    """Equal nested dicts/lists of tensors, arrays and plain values."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, th.Tensor):
        assert th.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def optimizers(agent) -> dict[str, th.optim.Optimizer]:
    found = {"actor": agent.actor.optimizer, "critic": agent.critic.optimizer}
    if getattr(agent, "ent_coef_optimizer", None) is not None:
        found["ent_coef"] = agent.ent_coef_optimizer
    return found


@pytest.mark.parametrize("algo", ["her_ddpg", "her_td3", "her_sac"])
def test_a_resumed_trainer_is_the_saved_one(tmp_path, algo):
    cfg = compose(*TINY, f"agent={algo}")
    saved = Trainer(cfg, LocalComm(), seed=0)
    saved.run_epoch()
    run_dir = RunDir(tmp_path)
    run_dir.save(saved.records, saved.state_dict())
    resumed = Trainer(cfg, LocalComm(), seed=0)
    resumed.load_state_dict(run_dir.load_checkpoint())

    a, b = saved.agent, resumed.agent
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy")  # actor, critics and targets
    for name, optimizer in optimizers(a).items():
        assert_same(optimizer.state_dict(), optimizers(b)[name].state_dict(), name)
    if algo == "her_sac":
        assert th.equal(a.log_ent_coef, b.log_ent_coef) and a.log_ent_coef.item() != 0.0  # trained, then restored
        # Restored in place: the entropy optimizer still steps the coefficient SAC reads.
        assert b.ent_coef_optimizer.param_groups[0]["params"][0] is b.log_ent_coef
    assert_same(a.normalizer.state_dict(), b.normalizer.state_dict(), "normalizer")
    assert (resumed.epoch, resumed.env_steps, resumed.wall_s) == (saved.epoch, saved.env_steps, saved.wall_s)
    assert resumed.updates == saved.updates == 4 and resumed.records == saved.records
    assert_same(a.replay_buffer.state_dict(), b.replay_buffer.state_dict(), "replay")
    assert a.replay_buffer.pos == b.replay_buffer.pos > 0 and b.replay_buffer.valid_indices().size > 0

    # The same gradient step from both (same batch, same noise) leaves the same networks:
    # optimizer moments, TD3's actor delay and SAC's coefficient all took part.
    th.manual_seed(1)
    np.random.seed(1)
    batch = a.replay_buffer.sample(16, env=a.normalizer)
    for agent in (a, b):
        th.manual_seed(2)
        agent.gradient_step(batch)
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy after a step")
    saved.close()
    resumed.close()


RUN = [*TINY, "evaluate=false"]


def killed_after(run_dir: Path, epochs: int, monkeypatch: pytest.MonkeyPatch) -> RunDir:
    """A run dir as a run stopped after ``epochs`` epochs leaves it (the set before kept)."""
    with monkeypatch.context() as patch:
        signal_after_rollouts(patch, epochs * 2)  # TINY's 2 cycles per epoch
        with pytest.raises(SystemExit):
            run_job(run_dir, *RUN, "epochs=3")
    return RunDir(run_dir)


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the replay tensors' bytes
    path.write_bytes(bytes(data))


class Payload:
    """What a tampered checkpoint would carry: unpickling it runs code (here, a file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.mark.parametrize(
    ("damage", "says"), [(truncate, "truncated or not a checkpoint"), (flip_a_byte, "corrupted"), (None, "refused")]
)
def test_a_bad_checkpoint_is_a_one_line_error_naming_it(tmp_path, monkeypatch, damage, says):
    run_dir = killed_after(tmp_path / "run", 2, monkeypatch)
    marker = tmp_path / "code-ran"
    if damage is None:  # tampered: a pickle that runs code where the state was
        th.save({"format": 2, "epoch": Payload(marker)}, run_dir.checkpoint)
    else:
        damage(run_dir.checkpoint)
    with pytest.raises(CheckpointError) as error:
        run_job(run_dir.path, *RUN, "epochs=3")
    message = str(error.value)
    assert message.startswith(f"{run_dir.checkpoint}: ") and says in message and "\n" not in message
    assert not marker.exists()


def test_on_bad_checkpoint_previous_resumes_from_the_set_before(tmp_path, monkeypatch):
    run_dir = killed_after(tmp_path / "run", 2, monkeypatch)
    truncate(run_dir.checkpoint)
    run_job(run_dir.path, *RUN, "epochs=3", "resume.on_bad_checkpoint=previous")
    assert (run_dir.path / "checkpoints" / "last.pt.bad").exists()  # kept to be looked at
    reference = tmp_path / "uninterrupted"
    run_job(reference, *RUN, "epochs=3")
    pd.testing.assert_frame_equal(
        pd.read_csv(run_dir.progress_csv).drop(columns=["wall_s", "cpu_s"]),
        pd.read_csv(reference / "progress.csv").drop(columns=["wall_s", "cpu_s"]),
    )


def test_the_app_reports_a_bad_checkpoint_in_one_line(tmp_path, monkeypatch):
    run_dir = killed_after(tmp_path / "run", 1, monkeypatch)
    truncate(run_dir.checkpoint)
    proc = run_app(*RUN, "epochs=3", f"hydra.run.dir={run_dir.path}", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"octosweep: error: {run_dir.checkpoint}: truncated")
    assert "Traceback" not in proc.stderr
