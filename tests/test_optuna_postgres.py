"""Two Optuna sweeper processes share one study on a real PostgreSQL server.

The server (tests/pg_server.py) is started by the fixture and stopped at teardown.
"""

import subprocess
from typing import Iterator

import optuna
import pytest
from optuna.trial import TrialState
from optuna_toy_app import sweep_command, sweep_env
from pg_server import BIN_DIRS, postgres_server

from hydra_plugins.octosweep_optuna_sweeper._impl import counted


@pytest.fixture
def postgres_url() -> Iterator[str]:
    if not BIN_DIRS:
        pytest.skip("PostgreSQL server binaries not found under /usr/lib/postgresql/*/bin (apt-get install postgresql)")
    with postgres_server() as url:
        yield url


def test_two_sweepers_share_one_study(tmp_path, postgres_url):
    record = tmp_path / "record"
    n_trials = 6
    args = (
        "+hydra.sweeper.params.x='interval(0, 1)'",
        f"hydra.sweeper.storage={postgres_url}",
        f"hydra.sweeper.n_trials={n_trials}",
        "hydra.sweeper.pruner.name=none",
        "hydra.sweeper.heartbeat_interval=1",
        "hydra.sweeper.grace_period=3",
        "epochs=2",
        "epoch_s=0.3",
        f"record_dir={record}",
    )
    sweepers = [
        subprocess.Popen(
            sweep_command(tmp_path / f"sweep{i}", *args),
            env=sweep_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    outputs = [p.communicate(timeout=120)[0] for p in sweepers]
    for proc, out in zip(sweepers, outputs, strict=True):
        assert proc.returncode == 0, out

    trials = optuna.load_study(study_name="octosweep", storage=postgres_url).trials
    budget = counted(trials)
    assert len(budget) == n_trials and all(t.state == TrialState.COMPLETE for t in budget)
    runs = [path.name.split("-") for path in record.iterdir()]  # "<trial number>-<pid>"
    numbers = sorted(int(number) for number, _ in runs)
    assert numbers == sorted(t.number for t in budget)  # every trial ran once, none twice
    pids = {int(pid) for _, pid in runs}
    assert pids == {p.pid for p in sweepers}  # and both sweepers took part
