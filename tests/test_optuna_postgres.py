"""Two Optuna sweeper processes share one study on a real PostgreSQL server.

The server is Debian's ``postgresql`` package (``.ci/run`` installs it), started by the
fixture in tmp_path on a free port and stopped at teardown.
"""
import glob
import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path
from typing import Iterator

import optuna
import pytest
from optuna.trial import TrialState

from hydra_plugins.octosweep_optuna_sweeper.optuna_sweeper import counted
from optuna_toy_app import sweep_command, sweep_env

BIN_DIRS = sorted(glob.glob("/usr/lib/postgresql/*/bin"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url() -> Iterator[str]:
    if not BIN_DIRS:
        pytest.skip("PostgreSQL server binaries not found under /usr/lib/postgresql/*/bin (apt-get install postgresql)")
    bin_dir = Path(BIN_DIRS[-1])
    # Not in tmp_path: pytest makes that private to root, and as root the server must run
    # as the package's postgres user (initdb and postgres refuse root).
    base = Path(tempfile.mkdtemp(prefix="octosweep-pg-"))
    data, sockets = base / "data", base / "sockets"
    data.mkdir()
    sockets.mkdir()
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    if as_user:
        for path in (base, data, sockets):
            shutil.chown(path, "postgres")
    port = free_port()
    subprocess.run([*as_user, bin_dir / "initdb", "-D", data, "-U", "postgres", "--auth=trust"],
                   check=True, capture_output=True)
    options = f"-h 127.0.0.1 -p {port} -k {sockets}"
    subprocess.run([*as_user, bin_dir / "pg_ctl", "-D", data, "-o", options, "-l", base / "server.log", "-w", "start"],
                   check=True, capture_output=True)
    try:
        subprocess.run([*as_user, bin_dir / "createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "octosweep"],
                       check=True, capture_output=True)
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/octosweep"
    finally:
        subprocess.run([*as_user, bin_dir / "pg_ctl", "-D", data, "-m", "fast", "-w", "stop"], capture_output=True)
        shutil.rmtree(base, ignore_errors=True)


def test_two_sweepers_share_one_study(tmp_path, postgres_url):
    record = tmp_path / "record"
    n_trials = 6
    args = ("+hydra.sweeper.params.x='interval(0, 1)'", f"hydra.sweeper.storage={postgres_url}",
            f"hydra.sweeper.n_trials={n_trials}", "hydra.sweeper.pruner.name=none",
            "hydra.sweeper.heartbeat_interval=1", "hydra.sweeper.grace_period=3",
            "epochs=2", "epoch_s=0.3", f"record_dir={record}")
    sweepers = [subprocess.Popen(sweep_command(tmp_path / f"sweep{i}", *args), env=sweep_env(),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outputs = [p.communicate(timeout=120)[0] for p in sweepers]
    for proc, out in zip(sweepers, outputs):
        assert proc.returncode == 0, out

    trials = optuna.load_study(study_name="octosweep", storage=postgres_url).trials
    budget = counted(trials)
    assert len(budget) == n_trials and all(t.state == TrialState.COMPLETE for t in budget)
    runs = [path.name.split("-") for path in record.iterdir()]  # "<trial number>-<pid>"
    numbers = sorted(int(number) for number, _ in runs)
    assert numbers == sorted(t.number for t in budget)  # every trial ran once, none twice
    pids = {int(pid) for _, pid in runs}
    assert pids == {p.pid for p in sweepers}  # and both sweepers took part
