"""Where an Optuna study lives: the storage URLs of the sweeper, its workers and its jobs.

One setting (``hydra.sweeper.storage``, handed to each job as ``trial.storage``) names it:

- an SQLAlchemy URL: ``sqlite:///<path>`` for one machine (the sweeper's default, in the
  sweep dir), ``postgresql+psycopg2://user@host/db`` for a database server;
- ``journal:<path>`` (also ``journal:///<absolute path>``): Optuna's JournalStorage, an
  append-only log on a shared file system, for clusters without a database server. Writers
  take turns through a lock made with ``symlink(2)`` beside the log
  (``JournalFileSymlinkLock``), which is atomic over NFS too; a relative path is made absolute
  against the directory the sweep starts in, so that every job finds the same file.

Both kinds keep heartbeats, so a trial whose process was killed is failed and re-queued:
RDBStorage in its own table, the journal through :class:`JournalHeartbeatStorage`. A URL that
cannot be opened is a :class:`StorageError` whose one line names the setting.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import Callable, Optional

import optuna
import sqlalchemy
from hydra.errors import CompactHydraException
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages import BaseStorage, RDBStorage
from optuna.storages._heartbeat import BaseHeartbeat  # public in name only: Optuna exports no path to it
from optuna.storages.journal import BaseJournalBackend, JournalFileBackend, JournalFileSymlinkLock, JournalStorage
from optuna.trial import FrozenTrial, TrialState

JOURNAL_SCHEME = "journal:"
# Trial system attribute: the time (seconds since the epoch) of a journal trial's last heartbeat.
HEARTBEAT_ATTR = "octosweep.heartbeat"

# Tries at opening a database whose tables another process is creating, a second apart.
RDB_CREATE_TRIES = 10

StaleTrialCallback = Callable[[optuna.Study, FrozenTrial], None]


class StorageError(CompactHydraException, ValueError):
    """A study storage that cannot be opened (Hydra prints a compact exception as its message
    alone; a ValueError is what the app reports as a user's mistake)."""


def journal_path(url: str) -> Optional[Path]:
    """The log file of a ``journal:`` URL, absolute; None for any other URL."""
    if not url.startswith(JOURNAL_SCHEME):
        return None
    path = url[len(JOURNAL_SCHEME) :]
    if path.startswith("//"):  # journal:///abs/path, written like a file URL
        path = path[2:]
    return Path(path).expanduser().absolute()


def normalized(url: str) -> str:
    """``url`` as every process can open it: a journal's path made absolute."""
    path = journal_path(url)
    return url if path is None else f"{JOURNAL_SCHEME}{path}"


def describe(url: str) -> str:
    """``url`` for a log line: a database password hidden."""
    if journal_path(url) is not None:
        return url
    try:
        return sqlalchemy.engine.make_url(url).render_as_string(hide_password=True)
    except sqlalchemy.exc.ArgumentError:
        return url


def open_storage(
    url: str,
    setting: str,
    heartbeat_interval: Optional[int] = None,
    grace_period: Optional[int] = None,
    stale_trial_callback: Optional[StaleTrialCallback] = None,
) -> BaseStorage:
    """Open the storage ``url`` (see the module docstring), with heartbeats when an interval
    is given; raise :class:`StorageError` naming ``setting`` if it cannot be opened."""
    path = journal_path(url)
    with warnings.catch_warnings():
        # Heartbeats are flagged experimental; the sweeper uses them on purpose.
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if path is not None:
            return _open_journal(path, url, setting, heartbeat_interval, grace_period, stale_trial_callback)
        heartbeat = {
            "heartbeat_interval": heartbeat_interval,
            "grace_period": grace_period,
            "heartbeat_stale_trial_callback": stale_trial_callback,
        }
        return _open_rdb(url, setting, heartbeat)


def _open_rdb(url: str, setting: str, heartbeat: dict) -> RDBStorage:
    """Connect, creating Optuna's tables if the database is new.

    Processes started together on an empty database race to create the tables; a loser's
    CREATE fails because the winner's exists (or is being made), and a later try finds them.
    """
    try:
        for _ in range(RDB_CREATE_TRIES - 1):
            try:
                return RDBStorage(url, **heartbeat)
            except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
                time.sleep(1.0)
        return RDBStorage(url, **heartbeat)
    except (sqlalchemy.exc.SQLAlchemyError, ImportError) as error:
        reason = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
        raise StorageError(f"{setting}: cannot open the study storage {describe(url)}: {reason}") from None


def _open_journal(
    path: Path,
    url: str,
    setting: str,
    heartbeat_interval: Optional[int],
    grace_period: Optional[int],
    stale_trial_callback: Optional[StaleTrialCallback],
) -> JournalHeartbeatStorage:
    """Open (or start) the journal at ``path``, checking first that this process can write
    there: the log is appended to and the lock is a new entry in its directory."""

    def fail(reason: str) -> StorageError:
        return StorageError(f"{setting}: cannot use the journal {url}: {reason}")

    if not path.parent.is_dir():
        raise fail(f"directory {path.parent} does not exist")
    if path.is_dir():
        raise fail(f"{path} is a directory")
    # access(2) answers for read-only file systems too, root included.
    if not os.access(path.parent, os.W_OK | os.X_OK):
        read_only = os.statvfs(path.parent).f_flag & os.ST_RDONLY
        raise fail(f"directory {path.parent} is {'on a read-only file system' if read_only else 'not writable'}")
    try:
        open(path, "ab").close()  # append mode: an existing study is never truncated
    except OSError as error:
        raise fail(error.strerror or str(error)) from None
    backend = JournalFileBackend(str(path), lock_obj=JournalFileSymlinkLock(str(path)))
    try:
        return JournalHeartbeatStorage(backend, heartbeat_interval, grace_period, stale_trial_callback)
    except (ValueError, KeyError, TypeError) as error:  # lines that do not parse as Optuna's log
        raise fail(f"{path} is not an Optuna journal ({type(error).__name__}: {error})") from None


class JournalHeartbeatStorage(JournalStorage, BaseHeartbeat):
    """Optuna's JournalStorage with heartbeats (Optuna's own keeps none), so that
    ``fail_stale_trials`` and ``RetryHeartbeatStaleTrialCallback`` work on a journal as on a
    database: a heartbeat is the time written as the trial's system attribute
    ``octosweep.heartbeat`` (one short line in the log per beat), and a running trial with
    no sign of life (:func:`last_alive`) for ``grace_period`` seconds is stale."""

    def __init__(
        self,
        backend: BaseJournalBackend,
        heartbeat_interval: Optional[int] = None,
        grace_period: Optional[int] = None,
        stale_trial_callback: Optional[StaleTrialCallback] = None,
    ) -> None:
        super().__init__(backend)
        self._heartbeat_interval = heartbeat_interval
        self._grace_period = grace_period if grace_period is not None else 2 * (heartbeat_interval or 0)
        self._stale_trial_callback = stale_trial_callback

    def record_heartbeat(self, trial_id: int) -> None:
        try:
            self.set_trial_system_attr(trial_id, HEARTBEAT_ATTR, time.time())
        except UpdateFinishedTrialError:
            pass  # another process took it as stale meanwhile: its retry runs elsewhere

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        now = time.time()
        running = self.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,))
        return [t._trial_id for t in running if now - last_alive(t) > self._grace_period]

    def get_heartbeat_interval(self) -> Optional[int]:
        return self._heartbeat_interval

    def get_heartbeat_stale_trial_callback(self) -> Optional[StaleTrialCallback]:
        return self._stale_trial_callback


def last_alive(trial: FrozenTrial) -> float:
    """When a journal trial last showed life: its last heartbeat or, if later, its start.

    The start counts too because a re-queued trial inherits the system attributes of the
    trial it retries, the old heartbeat among them, and it must not look stale in the moment
    between being taken and beating for the first time. Times come from the writers' clocks:
    the nodes' clocks must agree to well within ``grace_period`` (NTP sees to that).
    """
    start = trial.datetime_start.timestamp() if trial.datetime_start is not None else 0.0
    return max(float(trial.system_attrs.get(HEARTBEAT_ATTR, 0.0)), start)
