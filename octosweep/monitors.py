"""What a run shows while it trains, beside progress.csv: a progress bar, a log line per
epoch and TensorBoard scalars. Each is a :class:`Monitor`: told of every finished epoch, and
closed at the end with the reason the run stopped (SB3's callbacks are the model: one
class, one job). Only rank 0 shows anything.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import logging
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from tqdm import tqdm

from octosweep.config import plain
from octosweep.run_files import EpochRecord
from octosweep.stopping import StopReason

log = logging.getLogger(__name__)


class Monitor:
    """Shows a run's progress; this base shows nothing."""

    def epoch_done(self, record: EpochRecord) -> None:
        """Epoch ``record.epoch`` ended and is saved."""

    def close(self, reason: StopReason | None) -> None:
        """The run stopped for ``reason`` (None: an error ended it)."""


class ProgressBar(Monitor):
    """A tqdm bar over the epochs, with the last test success."""

    def __init__(self, total: int, initial: int, desc: str) -> None:
        self.bar = tqdm(total=total, initial=initial, desc=desc, unit="epoch")

    def epoch_done(self, record: EpochRecord) -> None:
        self.bar.update(1)
        self.bar.set_postfix(test_success=f"{record.test_success:.2f}")

    def close(self, reason: StopReason | None) -> None:
        self.bar.close()


class EpochLog(Monitor):
    """A log line per epoch, and one saying why the run stopped early."""

    def __init__(self, cfg: DictConfig) -> None:
        self.cfg = cfg
        self.epoch = 0

    def epoch_done(self, record: EpochRecord) -> None:
        self.epoch = record.epoch
        if record.curriculum_success is not None:  # it trained on a goal curriculum's nearer goals
            log.info("epoch %d: test success %.3f; training goals at scale %.2f, success there %.3f", record.epoch,
                     record.test_success, record.goal_scale, record.curriculum_success)  # fmt: skip
        else:
            log.info("epoch %d: test success %.3f", record.epoch, record.test_success)

    def close(self, reason: StopReason | None) -> None:
        stop = self.cfg.stop
        if reason == StopReason.solved:
            log.info("solved at epoch %d (stop.threshold %s for %d epochs): stopping", self.epoch, stop.threshold,
                     stop.patience)  # fmt: skip
        elif reason in (StopReason.max_cost, StopReason.beat_best):
            log.info("unsolved after epoch %d at its cost limit (stop.%s): stopping", self.epoch, reason.value)


class TensorBoardLog(Monitor):
    """Each progress row as TensorBoard scalars ``progress/<column>`` at step env_steps, in
    ``<run dir>/tensorboard/`` (SB3's logger)."""

    def __init__(self, directory: Path) -> None:
        from stable_baselines3.common.logger import configure

        self.logger = configure(str(directory), ["tensorboard"])

    def epoch_done(self, record: EpochRecord) -> None:
        for key, value in dataclasses.asdict(record).items():
            self.logger.record(f"progress/{key}", value)
        self.logger.dump(step=record.env_steps)

    def close(self, reason: StopReason | None) -> None:
        self.logger.close()


def check_tensorboard(cfg: DictConfig) -> None:
    """Stop with one line where ``logger=tensorboard`` lacks its package (every rank checks,
    so that all of them stop alike)."""
    if plain(cfg.logger) == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
        raise ValueError("logger=tensorboard needs the tensorboard package: pip install 'octosweep[tensorboard]'")


def monitors(cfg: DictConfig, run_dir: Path, first_epoch: int, writer: bool) -> list[Monitor]:
    """The monitors ``cfg`` asks for (none on ranks other than the writer)."""
    check_tensorboard(cfg)
    if not writer:
        return []
    shown: list[Monitor] = [EpochLog(cfg)]
    if show_progress(cfg):
        shown.append(ProgressBar(cfg.epochs, first_epoch, cfg.task.name))
    if plain(cfg.logger) == "tensorboard":
        shown.append(TensorBoardLog(run_dir / "tensorboard"))
    return shown


def show_progress(cfg: DictConfig) -> bool:
    """``progress_bar``, or when null: a bar in a single run on a terminal, none in multiruns."""
    if cfg.progress_bar is not None:
        return bool(cfg.progress_bar)
    return HydraConfig.get().mode != RunMode.MULTIRUN and sys.stderr.isatty()
