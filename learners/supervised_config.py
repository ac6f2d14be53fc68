"""The supervised learner's configuration (``configs/supervised_*.yaml`` field for field), the
env it trains in and its data (:mod:`learners.supervised`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from learners.checks import check_numbers
from learners.common import check_logger
from learners.sets import INPUTS, DataConfig, EvalSet, TrackerSpec, load_eval_sets
from trackenv.envs import functional as core
from trackenv.policy.covariance_network import CovarianceNetConfig

__all__ = ["SELECT", "LOSSES", "SupervisedConfig", "load_data"]

# Validation metric that picks the epoch: AMOTA, or the recall of all output boxes (AMOTA is a
# sum over the recall levels 1/40, 2/40, ... that the tracks reach, so the highest reachable
# level, set by this recall, dominates it), ties broken by AMOTA.
SELECT = ("amota", "recall")
# "tracking": the env's reward through the filter; "nll": per-detection Gaussian negative
# log-likelihood of the detection's error against its ground-truth box (and of the zero initial
# velocity against the true one), which makes d the expected squared error given the features.
LOSSES = ("tracking", "nll")


@dataclass(frozen=True)
class SupervisedConfig:
    """Everything of one supervised run (``configs/supervised_*.yaml`` field for field).

    ``tracker``: the tracker trained and evaluated behind (a run config's ``preset``,
    ``overrides``, ``existence``). ``window``: frames per truncated-BPTT window;
    ``segment_frames``: episode length (sequences are cut into segments at a random offset each
    epoch, each segment a fresh tracker); ``batch_segments``: environments stepped together (one
    optimiser step per window). ``gate``: the reward's BEV matching distance (m).
    ``blank_inputs``: observation entries replaced by zeros (ablation: ``score``, ``cav``).
    ``select``: the validation metric that picks the epoch. ``loss``: :data:`LOSSES`;
    ``nll_batch``: detections per CAV per NLL step. ``learn_velocity``: False keeps the
    velocity part of ``P0`` at the default (:func:`learners.supervised_nll.freeze_velocity`).
    ``logger``: the TorchRL logger of the curve (:func:`learners.common.make_logger`: ``csv``
    or ``tensorboard``, into ``out_dir/metrics``).
    """

    data: DataConfig = field(default_factory=DataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    action_scale: float = 1.0
    window: int = 10
    segment_frames: int = 100
    batch_segments: int = 8
    epochs: int = 20
    lr: float = 1e-3
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    gate: float = 2.0
    seed: int = 0
    blank_inputs: tuple[str, ...] = ()
    select: str = "recall"
    loss: str = "tracking"
    learn_velocity: bool = True
    nll_batch: int = 4096
    protocol: str = "reference"
    out_dir: str = "runs/supervised"
    checkpoint: str = ""
    threads: int = 1
    progress: bool = True
    logger: str = "csv"

    def __post_init__(self):
        check_logger(self.logger, "logger")
        check_numbers(self)
        if self.window < 1 or self.segment_frames < self.window or self.batch_segments < 1:
            raise ValueError(f"need window >= 1, segment_frames >= window, batch_segments >= 1 "
                             f"({self.window}, {self.segment_frames}, {self.batch_segments})")
        if self.epochs < 0 or not self.lr > 0 or self.weight_decay < 0 or not self.grad_clip > 0:
            raise ValueError(f"bad optimiser settings: epochs={self.epochs}, lr={self.lr}, "
                             f"weight_decay={self.weight_decay}, grad_clip={self.grad_clip}")
        if not self.gate > 0 or not self.action_scale > 0:
            raise ValueError(f"gate and action_scale must be > 0 ({self.gate}, "
                             f"{self.action_scale})")
        bad = sorted(set(self.blank_inputs) - set(INPUTS))
        if bad:
            raise ValueError(f"blank_inputs may name {INPUTS}, got {bad[0]!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.nll_batch < 1:
            raise ValueError(f"nll_batch must be >= 1, got {self.nll_batch}")
        if self.select not in SELECT:
            raise ValueError(f"select must be one of {SELECT}, got {self.select!r}")
        core.EnvConfig(window=self.window, gate=self.gate, action_scale=self.action_scale)

    def env_config(self, action_scale: float | None = None) -> core.EnvConfig:
        """The env this run trains and evaluates in (its tracker, gate, action scale; BEV maps
        in the observation when the network reads them)."""
        return core.EnvConfig(tracker=self.tracker.tracker_config(), window=self.window,
                              gate=self.gate, use_bev=self.net.use_bev,
                              action_scale=self.action_scale if action_scale is None
                              else action_scale)


def load_data(config: SupervisedConfig, *, test: bool = False
              ) -> tuple[EvalSet, EvalSet | None, EvalSet | None]:
    """``(train, val, test)`` (:func:`learners.sets.load_eval_sets`); ``test`` (the reported
    split: synthetic test seeds, or V2V4Real ``test_split``) only when asked for."""
    return load_eval_sets(config.data, test=test)
