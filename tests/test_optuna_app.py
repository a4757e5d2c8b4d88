"""The Optuna sweeper on the real training app (``python -m octosweep``), tiny config."""
import json
import subprocess
import sys

import optuna
from optuna.trial import TrialState

from optuna_toy_app import ROOT, sweep_env

TINY = ("task=random_direction", "epochs=2", "protocol.n_cycles=2", "protocol.n_batches=2",
        "protocol.n_test_rollouts=2", "task.eval_episodes=2")


def test_search_on_the_training_app(tmp_path):
    sweep_dir = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "octosweep", "-m", "+search=quick", f"hydra.sweep.dir={sweep_dir}",
           "hydra.sweeper.n_trials=2", *TINY]
    proc = subprocess.run(cmd, cwd=ROOT, env=sweep_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    study = optuna.load_study(study_name="tune_quick", storage=f"sqlite:///{sweep_dir / 'optuna.db'}")
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    results = {}
    for path in sweep_dir.rglob("result.json"):
        result = json.loads(path.read_text())
        config = path.with_name("config.yaml").read_text()
        results[float(result["objective"]["value"]), result["epochs"]] = config
    for trial in study.trials:
        # The app trained with the sampled params, reported every epoch and returned its objective.
        assert len(trial.intermediate_values) == 2
        assert (trial.value, 2) in results
        assert f"actor_lr: {trial.params['agent.actor_lr']}" in results[trial.value, 2]
    assert (sweep_dir / "optimization_results.yaml").exists()
