"""A run's identity: what determines its training, recorded in its run directory.

A run directory is found by its overrides alone (its name), but what a run trains also
depends on the presets those overrides pick (``conf/agent/her_fast.yaml``, a ``conf/tuned/``
file, a task file, the schema's defaults) and on the libraries that compute it. So every run
records, at its first start, its *identity*: the resolved config less the keys that change
nothing it trains (the keys ``conf/config.yaml`` keeps out of run directory names: logger,
progress bar, storage, ranks, ...), plus the versions of the packages that change its numbers
(torch, SB3). ``config.yaml`` holds the values, ``identity.json`` their fingerprint, the
versions and the code's commit.

Whenever the same run directory is used again (a finished run skipped, a checkpoint resumed,
a trial member re-queued), :func:`reconcile` compares the config at hand with the recorded
one before anything is trained; ``resume.on_config_change`` says what a difference does:
``error`` (one line naming each key and its two values), ``restart`` (the old run is moved
aside and the run trains afresh) or ``keep`` (go on as recorded; the change is logged and
kept in ``identity.json``). A different commit of the code only warns: fixing a typo must not
invalidate a study. ``analysis`` reads the same records to tell a stale run in a report.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf

from octosweep.config import CONF_DIR, ConfigChange, flatten, schema_defaults
from octosweep.files import write_json, write_text
from octosweep.provenance import NUMERIC_PACKAGES, source_commit, versions

log = logging.getLogger(__name__)

IDENTITY_FILE = "identity.json"
CONFIG_FILE = "config.yaml"
# Where a restart moves the old run's files (left out of analysis: a run's own folders are not searched).
REPLACED_DIR = ".replaced"
# What a run directory holds of a run besides Hydra's own .hydra/ and the lock.
RUN_FILES = (CONFIG_FILE, IDENTITY_FILE, "progress.csv", "result.json", "episodes.parquet", "evaluation.json",
             "tensorboard", "checkpoints")  # fmt: skip


@functools.cache
def untracked_keys() -> tuple[str, ...]:
    """The config keys that change nothing a run trains: ``conf/config.yaml``'s
    ``exclude_keys`` (the keys kept out of run directory names), less Hydra's own."""
    hydra_conf = OmegaConf.load(CONF_DIR / "config.yaml")
    keys = hydra_conf.hydra.job.config.override_dirname.exclude_keys
    return tuple(str(k) for k in keys if "/" not in str(k) and not str(k).startswith("hydra"))


def training_values(config: Mapping[str, Any]) -> dict[str, Any]:
    """The flattened config less :func:`untracked_keys`: what the identity compares."""
    skip = untracked_keys()
    return {
        key: value
        for key, value in flatten(config).items()
        if not any(key == k or key.startswith(k + ".") for k in skip)
    }


def with_source(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` and, for a fine-tuned run (``init_from``), what its source run is
    (octosweep.fine_tune.source_values): the run it starts from is part of what it trains."""
    if values.get("init_from") is None:
        return values
    from octosweep.fine_tune import source_values  # it reads run directories, this module records them

    return {**values, **source_values(values["init_from"])}


def fingerprint(values: Mapping[str, Any], package_versions: Mapping[str, str]) -> str:
    """A short hash of the training values and the versions that change numbers."""
    text = json.dumps({"config": dict(values), "versions": dict(package_versions)}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class Change:
    """A key whose recorded value differs from the config at hand."""

    key: str
    recorded: Any
    now: Any

    def __str__(self) -> str:
        return f"{self.key}: {_shown(self.recorded)} -> {_shown(self.now)}"


def _shown(value: Any) -> str:
    return "(absent)" if value is _ABSENT else json.dumps(value, default=str)


_ABSENT = object()


def _plain(value: Any) -> Any:
    return None if value is _ABSENT else value


@dataclass
class RunIdentity:
    """What a run is: its training values (config.yaml's, flattened), the versions of the
    packages that change its numbers, and (not part of the fingerprint) the code's commit."""

    values: dict[str, Any]
    versions: dict[str, str]
    commit: str | None = None
    # Changes a user went on with (resume.on_config_change=keep): when, and what.
    kept_changes: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def of(cls, cfg: DictConfig) -> RunIdentity:
        """The identity of the run ``cfg`` describes, on this machine's packages and code."""
        config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        return cls(with_source(training_values(config)), versions(NUMERIC_PACKAGES), source_commit())  # type: ignore[arg-type]

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.values, self.versions)

    def changes_from(self, recorded: RunIdentity, legacy: bool = False) -> list[Change]:
        """What differs between ``recorded`` (a run directory's) and this identity, key by
        key (versions as ``versions.<package>``). ``legacy``: the record predates identities,
        so keys it lacks (added to the schema since) are not compared."""
        changes = []
        for key in sorted(set(self.values) | set(recorded.values)):
            old, new = recorded.values.get(key, _ABSENT), self.values.get(key, _ABSENT)
            if legacy and old is _ABSENT:
                continue
            if old != new:
                changes.append(Change(key, old, new))
        for name in sorted(set(self.versions) | set(recorded.versions)):
            old, new = recorded.versions.get(name, _ABSENT), self.versions.get(name, _ABSENT)
            if old != new and not (legacy and old is _ABSENT):
                changes.append(Change(f"versions.{name}", old, new))
        return changes


class ConfigChanged(ValueError):
    """The run directory holds a run of another config; a ValueError: the app says it in one line."""


def read_identity(run_dir: Path) -> tuple[RunIdentity, bool] | None:
    """The identity recorded in ``run_dir`` and whether it is a legacy one (a run from
    before identities, read from its config.yaml and result.json); None where the directory
    holds no run yet."""
    config_file, identity_file = run_dir / CONFIG_FILE, run_dir / IDENTITY_FILE
    if not config_file.exists():
        return None
    recorded = flatten(OmegaConf.to_container(OmegaConf.load(config_file)))  # type: ignore[arg-type]
    # A key the schema gained since the run was recorded takes its default: what the run did.
    values = training_values({**schema_defaults(), **recorded})
    if identity_file.exists():
        record = json.loads(identity_file.read_text())
        values.update(record.get("source", {}))  # a fine-tuned run's source, as it was at its start
        return RunIdentity(values, record["versions"], record.get("commit"), record.get("kept_changes", [])), False
    result_file = run_dir / "result.json"
    recorded_versions: dict[str, str] = {}
    if result_file.exists():
        all_versions = json.loads(result_file.read_text()).get("versions") or {}
        recorded_versions = {k: v for k, v in all_versions.items() if k in NUMERIC_PACKAGES}
    return RunIdentity(values, recorded_versions), True


def has_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds anything a run left (progress, a result or a checkpoint)."""
    return any((run_dir / name).exists() for name in ("progress.csv", "result.json", "checkpoints"))


def record(run_dir: Path, identity: RunIdentity, cfg: DictConfig) -> None:
    """Write ``config.yaml`` and ``identity.json`` for a run that starts afresh."""
    write_text(run_dir / CONFIG_FILE, OmegaConf.to_yaml(cfg, resolve=True))
    write_json(run_dir / IDENTITY_FILE, _identity_json(identity))


def _identity_json(identity: RunIdentity) -> dict[str, Any]:
    source = {key: value for key, value in identity.values.items() if key.startswith("init_from.")}
    return {
        **({"source": source} if source else {}),
        "fingerprint": identity.fingerprint,
        "versions": identity.versions,
        "commit": identity.commit,
        "kept_changes": identity.kept_changes,
    }


def reconcile(run_dir: Path, cfg: DictConfig, on_change: str) -> RunIdentity:
    """Make ``run_dir`` a directory of the run ``cfg`` describes, before anything trains.

    Fresh (no run there yet): record the identity. Same identity: nothing to do (a legacy
    run gets its identity.json). Another one: raise :class:`ConfigChanged` naming every key
    that differs (``error``), move the old run aside and record the new one (``restart``), or
    go on, keeping a note of the change (``keep``). A different commit of the code warns.
    """
    identity = RunIdentity.of(cfg)
    found = read_identity(run_dir)
    if found is None or not has_run(run_dir):
        record(run_dir, identity, cfg)
        return identity
    recorded, legacy = found
    changes = identity.changes_from(recorded, legacy)
    if not changes:
        if legacy:
            write_json(run_dir / IDENTITY_FILE, _identity_json(RunIdentity(recorded.values, identity.versions)))
        elif recorded.commit != identity.commit and recorded.commit and identity.commit:
            log.warning("%s was started at commit %s; this code is %s", run_dir, recorded.commit, identity.commit)
        return recorded
    listed = "; ".join(map(str, changes))
    if on_change == ConfigChange.error.value:
        raise ConfigChanged(
            f"{run_dir} holds a run of another config ({listed}); rerun with "
            "resume.on_config_change=restart to train it afresh, or =keep to go on with it"
        )
    if on_change == ConfigChange.restart.value:
        aside = move_aside(run_dir)
        log.warning("%s: the config changed (%s); the old run is in %s, training afresh", run_dir, listed, aside)
        record(run_dir, identity, cfg)
        return identity
    log.warning("%s: the config changed (%s); going on with the run (resume.on_config_change=keep)", run_dir, listed)
    kept = [{"key": c.key, "recorded": _plain(c.recorded), "now": _plain(c.now)} for c in changes]
    identity.kept_changes = [*recorded.kept_changes, {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "changes": kept}]
    record(run_dir, identity, cfg)
    return identity


def move_aside(run_dir: Path) -> Path:
    """Move the run's files into ``<run_dir>/.replaced/<time>/`` (its checkpoints are
    deleted: only a resume needs them) and return that folder."""
    aside = run_dir / REPLACED_DIR / time.strftime("%Y%m%dT%H%M%S")
    aside.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        path = run_dir / name
        if name == "checkpoints":
            shutil.rmtree(path, ignore_errors=True)
        elif path.exists():
            path.rename(aside / name)
    return aside


def changes_since(run_dir: Path, cache: dict[tuple[str, ...], dict[str, Any]] | None = None) -> list[Change] | None:
    """What differs between the run that ``run_dir`` recorded and the run its overrides
    describe under today's presets and packages (a report's check for stale runs); None
    where the directory lacks an identity or Hydra's record of its overrides. ``cache``
    keeps the composed values per set of overrides but the seed, so that a sweep's seeds
    compose once. Raises ``ValueError`` where the overrides no longer compose."""
    from octosweep.config import compose

    found = read_identity(run_dir)
    overrides_file, hydra_file = run_dir / ".hydra" / "overrides.yaml", run_dir / ".hydra" / "hydra.yaml"
    if found is None or found[1] or not overrides_file.exists():
        return None
    recorded, _ = found
    overrides = [str(o) for o in OmegaConf.load(overrides_file)]
    searchpath = list(OmegaConf.load(hydra_file).hydra.searchpath) if hydra_file.exists() else []
    extra = [f"hydra.searchpath=[{','.join(searchpath)}]"] if searchpath else []
    key = tuple(sorted(o for o in overrides if not o.startswith("seed=")) + extra)
    cache = {} if cache is None else cache
    if key not in cache:
        try:
            cfg = compose(*key)
        except Exception as error:  # Hydra's errors have no common base but Exception
            raise ValueError(f"its overrides no longer compose ({str(error).splitlines()[0]})") from None
        cache[key] = training_values(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))  # type: ignore[arg-type]
    values = with_source({**cache[key], "seed": recorded.values.get("seed")})
    return RunIdentity(values, versions(NUMERIC_PACKAGES)).changes_from(recorded)
