"""Fine-tuning (``init_from=<run dir>``): a run that starts from another run's final policy."""

from __future__ import annotations

import json

import pytest
import torch as th
from conftest import TINY, run_command, run_job

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.fine_tune import start_from
from octosweep.rundir import RunDir, read_checkpoint
from octosweep.trainer import Trainer

# The fine-tuned runs' own task: another map than the source's.
TARGET = ["task=wall_near", "protocol.rollout_share=0.01"]


def _policy(run) -> dict[str, th.Tensor]:
    return read_checkpoint(RunDir(run).checkpoint)["parameters"]["policy"]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    run = tmp_path_factory.mktemp("source") / "run"
    run_job(run, *TINY, "epochs=2", "seed=5")
    return run


def test_a_fine_tune_starts_from_the_source_policy_and_normaliser(tmp_path, source, tiny):
    """Epoch 0 of the fine-tuned run is the source's final policy and normaliser, with its
    own fresh optimisers, empty replay and counters; it then trains on its own task."""
    trainer = Trainer(compose(*tiny, *TARGET, f"init_from={source}"), LocalComm(), 0)
    fresh = {k: v.clone() for k, v in trainer.agent.policy.state_dict().items()}
    start_from(trainer, source)
    loaded = trainer.agent.policy.state_dict()
    wanted = _policy(source)
    assert loaded.keys() == wanted.keys()
    assert all(th.equal(loaded[k], wanted[k]) for k in wanted)
    assert any(not th.equal(loaded[k], fresh[k]) for k in wanted)
    saved = read_checkpoint(RunDir(source).checkpoint)["normalizer"]
    stats = trainer.normalizer.state_dict()
    assert all(th.equal(th.from_numpy(stats[name][0]), total) for name, (total, _) in saved.items())
    assert trainer.updates == 0 and trainer.replay_buffer.size() == 0
    assert not trainer.agent.actor.optimizer.state and not trainer.agent.critic.optimizer.state
    trainer.close()

    run = tmp_path / "tuned"
    run_job(run, *tiny, *TARGET, "epochs=1", f"init_from={source}")
    assert json.loads((run / "result.json").read_text())["status"] == "complete"
    identity = json.loads((run / "identity.json").read_text())
    source_identity = json.loads((source / "identity.json").read_text())
    assert identity["source"] == {
        "init_from.fingerprint": source_identity["fingerprint"],
        "init_from.updates": json.loads((source / "result.json").read_text())["updates"],
    }
    assert any(not th.equal(_policy(run)[k], _policy(source)[k]) for k in wanted)  # it trained on


def test_a_source_trained_again_makes_another_run(tmp_path, tiny):
    """The source's fingerprint and updates are part of the fine-tuned run's identity: the
    same command after the source was trained again (another seed) is refused, naming it."""
    source = tmp_path / "source"
    run_job(source, *tiny, "epochs=1")
    run = tmp_path / "tuned"
    run_job(run, *tiny, "epochs=1", f"init_from={source}")
    run_job(run, *tiny, "epochs=1", f"init_from={source}")  # the same: skipped, no error
    run_job(source, *tiny, "epochs=1", "seed=1", "resume.on_config_change=restart")
    with pytest.raises(ValueError, match=r"holds a run of another config \(init_from\.fingerprint: "):
        run_job(run, *tiny, "epochs=1", f"init_from={source}")


@pytest.mark.parametrize(
    "make_source, message",
    [
        (lambda path, tiny: None, "is not a run directory"),
        (lambda path, tiny: run_job(path, *tiny, "epochs=1", "agent.hidden_size=8"), "does not fit this run's agent"),
    ],
)
def test_a_bad_source_is_one_line(tmp_path, capsys, tiny, make_source, message):
    source = tmp_path / "source"
    make_source(source, tiny)
    code, err = run_command(capsys, *tiny, "epochs=1", f"hydra.run.dir={tmp_path / 'run'}", f"init_from={source}")
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_an_unfinished_source_is_refused(tmp_path, tiny):
    source = tmp_path / "source"
    run_job(source, *tiny, "epochs=1")
    (source / "result.json").unlink()
    with pytest.raises(ValueError, match="has not finished"):
        run_job(tmp_path / "run", *tiny, "epochs=1", f"init_from={source}")
