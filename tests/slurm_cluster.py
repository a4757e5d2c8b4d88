"""A throwaway one-node SLURM cluster on localhost, for the tests and ``make smoke``.

Debian's ``slurm-wlm`` (slurmctld + slurmd) and ``munge`` (``.ci/run`` installs them), run
as root without systemd: :func:`slurm_cluster` writes a ``slurm.conf`` whose every state,
log, pid and spool path lies in a temporary directory, starts ``munged`` (SLURM's
authentication) with its own key and socket, then ``slurmctld`` and ``slurmd``, waits until
``sinfo`` shows the node idle, and stops them all on exit. Clients find the cluster through
``SLURM_CONF``, which it sets while the cluster is up.

``proctrack/linuxproc`` and ``task/none`` keep slurmd off cgroups, which a container may
not let it manage; there is no accounting database, so ``sacct`` answers nothing.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

DAEMONS = ("munged", "slurmctld", "slurmd")
CLIENTS = ("sinfo", "sbatch", "srun", "squeue", "scontrol", "scancel")
PARTITION = "debug"
START_TIMEOUT_S = 60.0


def missing_programs() -> list[str]:
    """The daemons and clients this machine lacks (empty: a cluster can start)."""
    return [name for name in (*DAEMONS, *CLIENTS) if shutil.which(name) is None]


def _free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def _memory_mb() -> int:
    """This machine's memory in MB, less a margin: slurmd drains a node that claims more."""
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) // 1024 * 9 // 10
    return 1024


@dataclass
class Cluster:
    """A running cluster: its config file, its one partition and node, where its logs are."""

    conf: Path
    partition: str
    node: str
    cpus: int
    base: Path

    @property
    def env(self) -> dict[str, str]:
        """What a client process needs to reach this cluster."""
        return {"SLURM_CONF": str(self.conf)}

    def logs(self) -> str:
        """The daemons' logs, for a failure message."""
        parts = []
        for name in ("munged.log", "slurmctld.log", "slurmd.log"):
            path = self.base / name
            if path.exists():
                parts.append(f"== {name}\n" + "\n".join(path.read_text(errors="replace").splitlines()[-30:]))
        return "\n".join(parts)


def write_config(base: Path, node: str, cpus: int) -> Path:
    """slurm.conf (and an empty-of-cgroups cgroup.conf beside it) for one node, ``node``."""
    ctld_port, slurmd_port = _free_ports(2)
    for sub in ("state", "spool"):
        (base / sub).mkdir(exist_ok=True)
    settings = {
        "ClusterName": "octosweep",
        "SlurmctldHost": f"{node}(127.0.0.1)",
        "SlurmUser": "root",
        "SlurmdUser": "root",
        "SlurmctldPort": ctld_port,
        "SlurmdPort": slurmd_port,
        "AuthType": "auth/munge",
        "CredType": "cred/munge",
        "AuthInfo": f"socket={base / 'munge.socket'}",
        "StateSaveLocation": base / "state",
        "SlurmdSpoolDir": base / "spool",
        "SlurmctldPidFile": base / "slurmctld.pid",
        "SlurmdPidFile": base / "slurmd.pid",
        "SlurmctldLogFile": base / "slurmctld.log",
        "SlurmdLogFile": base / "slurmd.log",
        # No cgroups: a container need not let slurmd create them.
        "ProctrackType": "proctrack/linuxproc",
        "TaskPlugin": "task/none",
        "JobAcctGatherType": "jobacct_gather/none",
        "AccountingStorageType": "accounting_storage/none",
        "MpiDefault": "none",
        # Cores are what jobs share: two 1-CPU jobs run side by side on a 2-CPU node.
        "SelectType": "select/cons_tres",
        "SelectTypeParameters": "CR_Core",
        "SchedulerType": "sched/backfill",
        "ReturnToService": 2,
        # A cancelled or requeued job's processes get SIGKILL 2 s after SIGTERM (default 30).
        "KillWait": 2,
        "InactiveLimit": 0,
        "SlurmdTimeout": 60,
    }
    lines = [f"{key}={value}" for key, value in settings.items()]
    lines.append(f"NodeName={node} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={_memory_mb()} State=UNKNOWN")
    lines.append(f"PartitionName={PARTITION} Nodes={node} Default=YES MaxTime=INFINITE State=UP")
    conf = base / "slurm.conf"
    conf.write_text("\n".join(lines) + "\n")
    (base / "cgroup.conf").write_text("CgroupPlugin=autodetect\nIgnoreSystemd=yes\n")
    return conf


def _munge_key(path: Path) -> None:
    path.write_bytes(os.urandom(1024))
    path.chmod(0o400)


def _pid(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _stop(pid_file: Path) -> None:
    """Stop the daemon whose pid ``pid_file`` holds and wait for it to go."""
    pid = _pid(pid_file)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _node_idle(env: dict[str, str]) -> bool:
    proc = subprocess.run(["sinfo", "--noheader", "--format=%t"], env=env, capture_output=True, text=True, timeout=10)
    return proc.returncode == 0 and proc.stdout.strip() in ("idle", "mix", "alloc")


@contextmanager
def slurm_cluster(cpus: int | None = None) -> Iterator[Cluster]:
    """Start munged, slurmctld and slurmd on localhost; yield the cluster; stop them."""
    missing = missing_programs()
    if missing:
        raise FileNotFoundError(f"SLURM not installed (no {', '.join(missing)}): apt-get install slurm-wlm munge")
    node = socket.gethostname().split(".")[0]
    cpus = cpus or os.cpu_count() or 1
    # Not pytest's tmp_path: slurmd's paths must be short enough for its sockets.
    base = Path(tempfile.mkdtemp(prefix="octosweep-slurm-"))
    conf = write_config(base, node, cpus)
    _munge_key(base / "munge.key")
    env = {**os.environ, "SLURM_CONF": str(conf)}
    cluster = Cluster(conf, PARTITION, node, cpus, base)
    try:
        subprocess.run(
            ["munged", "--force", f"--key-file={base / 'munge.key'}", f"--socket={base / 'munge.socket'}",
             f"--pid-file={base / 'munged.pid'}", f"--log-file={base / 'munged.log'}",
             f"--seed-file={base / 'munged.seed'}"],
            check=True, capture_output=True, timeout=30,
        )  # fmt: skip
        subprocess.run(["slurmctld", "-f", str(conf)], env=env, check=True, capture_output=True, timeout=30)
        subprocess.run(["slurmd", "-f", str(conf), "-N", node], env=env, check=True, capture_output=True, timeout=30)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not _node_idle(env):
            if time.monotonic() > deadline:
                raise RuntimeError(f"the SLURM node did not come up in {START_TIMEOUT_S:.0f} s:\n{cluster.logs()}")
            time.sleep(0.5)
        previous = os.environ.get("SLURM_CONF")
        os.environ["SLURM_CONF"] = str(conf)
        try:
            yield cluster
        finally:
            if previous is None:
                os.environ.pop("SLURM_CONF", None)
            else:
                os.environ["SLURM_CONF"] = previous
    finally:
        subprocess.run(["scancel", "--full", "--quiet", "--user=root"], env=env, capture_output=True, timeout=30)
        for daemon in ("slurmd", "slurmctld", "munged"):
            _stop(base / f"{daemon}.pid")
        shutil.rmtree(base, ignore_errors=True)
