"""The bookkeeping a PPO-style training run shares (:func:`learners.pg_common.run`,
:func:`learners.ppo_lifecycle.run`): the Adam optimiser over the policy and the critic, the log
(with its TorchRL logger), the best held-out iteration, ``--resume`` from ``out_dir/last.pt``,
and after each iteration its record, the checkpoint and the learning curve."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from learners.common import (
    RunLog,
    make_logger,
    plot_learning_curve,
    resume_checkpoint,
    save_checkpoint,
)
from trackenv.config_io import to_dict

__all__ = ["IterationRun"]


class IterationRun:
    """One run of ``config`` (a :class:`learners.pg_config.PPOFields`) writing under ``out``.

    ``optimizer``: Adam, ``config.lr`` on ``net``, ``config.value_lr`` on ``value``.
    ``runlog``, ``best`` (``{"iteration", "amota"}``), ``first`` (the first iteration still to
    run), ``env_steps``, ``wall`` (seconds trained) and ``payload`` (the resumed checkpoint, or
    None) start fresh, or from ``out/last.pt`` with ``resume`` when its ``identity`` and
    settings (learning rates, seed) match.
    """

    def __init__(self, config, out: Path, *, net: nn.Module, value: nn.Module, identity: dict,
                 resume: bool, log=print):
        self.config, self.out, self.identity = config, out, identity
        self.modules = {"net": net, "value": value}
        self.optimizer = torch.optim.Adam([
            {"params": list(net.parameters()), "lr": config.lr},
            {"params": list(value.parameters()), "lr": config.value_lr}])
        self.settings = {"lr": config.lr, "value_lr": config.value_lr, "seed": config.seed}
        logger = make_logger(config.logger, out)
        self.runlog = RunLog(out / "log", logger=logger, step="iteration")
        self.best = {"iteration": -1, "amota": -math.inf}
        self.first, self.env_steps, self.wall = 1, 0, 0.0
        self.payload = resume_checkpoint(out, resume=resume, modules=self.modules,
                                         optimizers={"adam": self.optimizer},
                                         identity=identity, settings=self.settings)
        if self.payload is not None:
            self.runlog = RunLog(out / "log", self.payload["history"], logger=logger,
                                 step="iteration")
            extra = self.payload["extra"]
            self.best, self.env_steps, self.wall = extra["best"], extra["env_steps"], extra["wall"]
            self.first = self.payload["epoch"] + 1
            log(f"resumed after iteration {self.payload['epoch']}")

    def end_iteration(self, iteration: int, record: dict, *, panels, title: str) -> None:
        """Append ``record``, write ``out/last.pt`` (modules, optimiser, history, best, counters,
        config) and redraw ``out/curve.png`` with ``panels``."""
        self.runlog.append(record)
        save_checkpoint(self.out / "last.pt", epoch=iteration, modules=self.modules,
                        optimizers={"adam": self.optimizer}, history=self.runlog.records,
                        extra={"best": self.best, "env_steps": self.env_steps,
                               "wall": self.wall, "config": to_dict(self.config)},
                        identity=self.identity, settings=self.settings)
        plot_learning_curve(self.runlog.records, self.out / "curve.png", x="iteration",
                            panels=panels, title=title)

    def summary(self) -> dict:
        """The run's return value: ``best``, ``history``, ``env_steps``, ``wall``, ``out_dir``."""
        return {"best": self.best, "history": self.runlog.records, "env_steps": self.env_steps,
                "wall": self.wall, "out_dir": str(self.out)}
