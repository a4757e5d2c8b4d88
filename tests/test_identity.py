"""A run is what its config says: a run directory whose run had another config is never
skipped, resumed or reported silently (octosweep.identity)."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pandas as pd
import pytest
from conftest import TINY, run_command, run_job
from omegaconf import OmegaConf

from octosweep.identity import ConfigChanged, RunIdentity, read_identity, training_values

TINY_ARGS = [a for a in TINY if not a.startswith("agent.hidden_size")]


def preset_dir(root: Path, hidden_size: int) -> Path:
    """A config search path with an agent preset ``probe``: what a user edits between runs."""
    (root / "agent").mkdir(parents=True, exist_ok=True)
    (root / "agent" / "probe.yaml").write_text(
        f"defaults:\n  - her_ddpg\n  - _self_\nname: probe\nhidden_size: {hidden_size}\n"
    )
    return root


def user_command(run_dir: Path, presets: Path, *extra: str) -> list[str]:
    return [*TINY_ARGS, "epochs=1", "agent=probe", f"hydra.searchpath=[file://{presets}]", f"hydra.run.dir={run_dir}",
            *extra]  # fmt: skip


def test_an_edited_preset_stops_with_one_line_and_restart_trains_afresh(tmp_path, capsys):
    run_dir = tmp_path / "run"
    code, _ = run_command(capsys, *user_command(run_dir, preset_dir(tmp_path / "a", 8)))
    assert code == 0 and (run_dir / "result.json").exists()
    first = json.loads((run_dir / "result.json").read_text())
    assert json.loads((run_dir / "identity.json").read_text())["fingerprint"]

    # The user edits the preset: 8 -> 16; the run directory's name is the same.
    edited = preset_dir(tmp_path / "b", 16)
    code, err = run_command(capsys, *user_command(run_dir, edited))
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and "Traceback" not in err
    assert lines[-1].startswith("octosweep: error: ") and "agent.hidden_size: 8 -> 16" in lines[-1]
    assert "resume.on_config_change=restart" in lines[-1]
    assert json.loads((run_dir / "result.json").read_text()) == first  # nothing skipped or trained
    assert "hidden_size: 8" in (run_dir / "config.yaml").read_text()

    code, _ = run_command(capsys, *user_command(run_dir, edited, "resume.on_config_change=restart"))
    assert code == 0
    assert "hidden_size: 16" in (run_dir / "config.yaml").read_text()
    assert json.loads((run_dir / "result.json").read_text())["finished_at"] >= first["finished_at"]
    (aside,) = (run_dir / ".replaced").iterdir()  # the old run, kept to be looked at
    assert "hidden_size: 8" in (aside / "config.yaml").read_text() and (aside / "result.json").exists()
    # The same command again: its run is there and finished.
    code, _ = run_command(capsys, *user_command(run_dir, edited))
    assert code == 0


def test_a_killed_run_is_not_resumed_under_another_config(tmp_path):
    run_dir = tmp_path / "run"
    run_job(run_dir, *TINY, "epochs=1")
    (run_dir / "result.json").unlink()  # killed after its checkpoint, before the end
    with pytest.raises(ConfigChanged, match=r"protocol.batch_size: 16 -> 32"):
        run_job(run_dir, *TINY, "epochs=1", "protocol.batch_size=32")
    assert not (run_dir / "result.json").exists()
    # keep: go on with it, the change noted.
    run_job(run_dir, *TINY, "epochs=1", "protocol.batch_size=32", "resume.on_config_change=keep")
    (kept,) = json.loads((run_dir / "identity.json").read_text())["kept_changes"]
    assert kept["changes"] == [{"key": "protocol.batch_size", "recorded": 16, "now": 32}]
    assert len(pd.read_csv(run_dir / "progress.csv")) == 1  # resumed, not retrained


def test_keys_that_train_nothing_and_the_code_version_change_no_identity(tmp_path, caplog):
    run_dir = tmp_path / "run"
    run_job(run_dir, *TINY, "epochs=1")
    identity = json.loads((run_dir / "identity.json").read_text())
    identity["commit"] = "0000000"  # started at another commit: a warning, no stop
    (run_dir / "identity.json").write_text(json.dumps(identity))
    run_job(run_dir, *TINY, "epochs=1", "progress_bar=true", "logger=none", "mpi.check_every=5", "name=other")
    assert "was started at commit 0000000" in caplog.text
    # A package version that changes the numbers does.
    identity["versions"]["torch"] = "0.0.1"
    (run_dir / "identity.json").write_text(json.dumps(identity))
    with pytest.raises(ConfigChanged, match=r"versions.torch: \"0.0.1\" -> "):
        run_job(run_dir, *TINY, "epochs=1")


def test_a_legacy_run_is_compared_by_its_config_yaml(tmp_path):
    run_dir = tmp_path / "run"
    run_job(run_dir, *TINY, "epochs=1")
    (run_dir / "identity.json").unlink()  # a run from before identities
    run_job(run_dir, *TINY, "epochs=1")  # the same config: adopted
    assert (run_dir / "identity.json").exists()
    (run_dir / "identity.json").unlink()
    with pytest.raises(ConfigChanged, match=r"agent.actor_lr: 0.001 -> 0.002"):
        run_job(run_dir, *TINY, "epochs=1", "agent.actor_lr=0.002")


def test_a_key_added_to_the_schema_since_a_run_takes_its_default_there(tmp_path):
    run_dir = tmp_path / "run"
    run_job(run_dir, *TINY, "epochs=1")
    config = OmegaConf.load(run_dir / "config.yaml")
    del config.agent.n_quantiles  # a run recorded before the key existed
    OmegaConf.save(config, run_dir / "config.yaml")
    run_job(run_dir, *TINY, "epochs=1")  # the same config: the finished run is kept
    assert json.loads((run_dir / "result.json").read_text())["status"] == "complete"
    with pytest.raises(ConfigChanged, match=r"agent.n_quantiles: 25 -> 5"):
        run_job(run_dir, *TINY, "epochs=1", "agent.n_quantiles=5")


def test_a_requeued_trial_member_finds_its_run_and_a_changed_one_stops(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(study_name="s", storage=url, direction="maximize")
    run_dir = tmp_path / "member"

    def member(number: int, *extra: str) -> float | None:
        trial = [f"trial.storage={url}", "trial.study_name=s", f"trial.number={number}"]
        return run_job(run_dir, *TINY, "epochs=1", *trial, *extra)

    first = member(study.ask().number)
    # Re-queued under a new trial number with the same params: the finished member is reused.
    assert member(study.ask().number) == first
    with pytest.raises(ConfigChanged, match=r"agent.polyak: 0.95 -> 0.9"):
        member(study.ask().number, "agent.polyak=0.9")


def test_identity_leaves_out_the_keys_kept_out_of_run_directory_names():
    values = training_values({"seed": 1, "trial": {"number": 3}, "mpi": {"ranks": 2, "grad_reduce": "mean"}})
    assert values == {"seed": 1, "mpi.grad_reduce": "mean"}
    a = RunIdentity({"seed": 1}, {"torch": "1"})
    assert a.fingerprint == RunIdentity({"seed": 1}, {"torch": "1"}, commit="x").fingerprint  # commit: no part
    assert a.fingerprint != RunIdentity({"seed": 2}, {"torch": "1"}).fingerprint
    assert [str(c) for c in RunIdentity({"seed": 2, "x": 1}, {}).changes_from(a)] == [
        "seed: 1 -> 2",
        "x: (absent) -> 1",
        'versions.torch: "1" -> (absent)',
    ]


def test_an_empty_directory_has_no_identity(tmp_path):
    assert read_identity(tmp_path) is None


def test_a_sweep_over_an_edited_preset_fails_its_jobs_with_the_line(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    args = [*TINY_ARGS, "epochs=1", "agent=probe", f"hydra.sweep.dir={sweep}", "seed=0,1"]
    code, _ = run_command(capsys, "-m", *args, f"hydra.searchpath=[file://{preset_dir(tmp_path / 'a', 8)}]")
    assert code == 0 and len(list(sweep.glob("*/*/result.json"))) == 2
    code, err = run_command(capsys, "-m", *args, f"hydra.searchpath=[file://{preset_dir(tmp_path / 'b', 16)}]")
    assert code == 1 and "Traceback" not in err
    assert "octosweep: error: " in err and "agent.hidden_size: 8 -> 16" in err


def test_the_report_skips_a_run_whose_preset_was_edited_since(tmp_path, capsys):
    from analysis.load import load_runs

    presets = preset_dir(tmp_path / "conf", 8)
    run_dir = tmp_path / "sweep" / "run"
    code, _ = run_command(capsys, *user_command(run_dir, presets))
    assert code == 0
    assert len(load_runs([tmp_path / "sweep"]).runs) == 1
    preset_dir(presets, 16)  # the user edits the preset in place
    loaded = load_runs([tmp_path / "sweep"])
    assert loaded.runs.empty
    (problem,) = loaded.issues["problem"]
    assert problem.startswith("stale: ") and "agent.hidden_size: 8 -> 16" in problem


def test_a_tuned_file_shows_in_the_config_and_the_variant_label():
    from analysis.load import assign_variants
    from octosweep.config import compose

    assert compose("agent=her_fast", "task=wall_blind").tuned == "her_fast_wall_blind"
    assert compose("agent=her_fast", "task=wall_far").tuned is None
    runs = pd.DataFrame(
        {
            "task": ["WallBlind", "WallFar", "WallBlind", "WallFar"],
            "agent": ["her_fast", "her_fast", "her_ddpg", "her_ddpg"],
            "tuned": ["her_fast_wall_blind", None, None, None],
        }
    )
    labels = assign_variants(runs, by=["agent"])["variant"].tolist()
    assert labels == ["her_fast +tuned", "her_fast +tuned", "her_ddpg", "her_ddpg"]
