"""Hydra callback: write the sweep's grid files when a multirun ends.

Wired in ``conf/config.yaml`` (``hydra.callbacks.report``). It holds a lock on the sweep root
from the first job to the report, so a second sweep into the same folder is refused. A report problem must never turn a
finished sweep into a failed command, so every report error is logged, not raised;
``python -m fusionlab.analysis report SWEEP_DIR`` redoes it. A job that did not finish does:
after the grid files are written the command exits 1 naming those cells, unless
``sweep.allow_failures=true``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from .report import write_report
from .suite import DEFAULT_BASELINE
from .sweep import collect, describe
from .world_check import write_world_check

log = logging.getLogger(__name__)


class ReportCallback(Callback):
    """Calls :func:`fusionlab.analysis.report.write_report` on ``hydra.sweep.dir`` after the last job."""

    def __init__(
        self, delta: bool = False, metrics: Sequence[str] = ("mAP", "NDS"), plot: bool = True,
        baseline: str = DEFAULT_BASELINE, world_check: bool = False,
    ) -> None:
        self.world_check = bool(world_check)  # also print the world check (experiment=world_check)
        self.baseline = str(baseline)  # the corruption suite's RRA / CE baseline
        self.delta = bool(delta)
        self.metrics = tuple(str(m) for m in metrics)
        self.plot = bool(plot)

    def __getstate__(self) -> dict:
        """Launchers send the callbacks to their workers: the sweep lock stays with the process
        that holds it."""
        return {k: v for k, v in self.__dict__.items() if k != "_lock"}

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        """A single job's output folder, checked before Hydra writes into it (``.hydra/``, the log
        file): one that cannot be created, or is read-only without a record, ends the command in
        one line; a read-only one holding a record is left unwritten, so a finished job can still
        be checked and skipped."""
        run_dir = Path(str(config.hydra.run.dir))
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise SystemExit(f"fusionlab: cannot create the output folder {run_dir}: {err.strerror or err}; "
                             f"set hydra.run.dir to a folder that can be written") from None
        if os.access(run_dir, os.W_OK):
            return
        if not (run_dir / "metrics.json").is_file():
            raise SystemExit(f"fusionlab: the output folder {run_dir} is read-only and holds no job record "
                             f"to check; set hydra.run.dir to a folder that can be written")
        with read_write(config.hydra), open_dict(config.hydra):
            config.hydra.output_subdir = None  # no .hydra/
            logging_cfg = config.hydra.job_logging
            for node in (logging_cfg.get("root") or {}, *(logging_cfg.get("loggers") or {}).values()):
                if "handlers" in node:
                    node.handlers = [h for h in node.handlers if h != "file"]
            if "file" in (logging_cfg.get("handlers") or {}):
                del logging_cfg.handlers["file"]  # a FileHandler opens its file when configured

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Hold the sweep root's lock for the whole sweep: a second sweep into the same
        ``hydra.sweep.dir`` would overwrite multirun.yaml and mix its grid with this one's."""
        self._lock = hold_sweep_lock(Path(str(config.hydra.sweep.dir)))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            self._end(config)
        finally:
            lock = getattr(self, "_lock", None)
            if lock is not None:
                lock.release()
                self._lock = None

    def _end(self, config: DictConfig) -> None:
        try:
            sweep_dir = Path(str(config.hydra.sweep.dir))
            paths = write_report(
                sweep_dir, metrics=self.metrics, delta=self.delta, plot=self.plot, echo=True,
                baseline=self.baseline,
            )
            log.info("sweep report: %s", ", ".join(str(p) for p in paths.values()))
            if self.world_check:
                write_world_check(sweep_dir)
        except ValueError as err:  # a refusal (e.g. it would replace a fuller grid): its reason
            log.error("fusionlab sweep report not written: %s", err)
        except Exception:  # noqa: BLE001 - a report bug must not fail a finished sweep
            log.exception(
                "fusionlab sweep report failed; rerun it with `python -m fusionlab.analysis report "
                "SWEEP_DIR` once fixed"
            )
        if not OmegaConf.select(config, "sweep.allow_failures", default=False):
            exit_unless_all_ok(OmegaConf.select(config, "hydra.sweep.dir", default=None))


LOCK = ".sweep.lock"


def hold_sweep_lock(sweep_dir: Path) -> FileLock:
    """The lock of a sweep root, held; SystemExit in one line when another sweep holds it or the
    folder cannot be written."""
    lock = FileLock(str(sweep_dir / LOCK), timeout=0)
    try:
        sweep_dir.mkdir(parents=True, exist_ok=True)
        lock.acquire()
    except Timeout:
        raise SystemExit(f"fusionlab: another sweep is running in {sweep_dir} (it holds {sweep_dir / LOCK}); "
                         f"give this one its own hydra.sweep.dir, or rerun it once that one ends") from None
    except OSError as err:
        raise SystemExit(f"fusionlab: cannot write to the sweep folder {sweep_dir}: "
                         f"{err.strerror or err}") from None
    return lock


def exit_unless_all_ok(sweep_dir) -> None:
    """SystemExit (status 1) naming every job of the sweep that failed or did not finish."""
    try:
        rows = collect(Path(str(sweep_dir)))
    except Exception:  # noqa: BLE001 - nothing readable: the report error above says why
        return
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        lines = "\n".join(f"  {describe(r)}" for r in bad)
        raise SystemExit(f"fusionlab: {len(bad)} of {len(rows)} jobs in {sweep_dir} did not finish "
                         f"(the grid files mark them; sweep.allow_failures=true exits 0):\n{lines}")
