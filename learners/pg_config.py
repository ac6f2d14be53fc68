"""The configuration of a REINFORCE or PPO run (``configs/{ppo,reinforce}_*.yaml``).

- :class:`PPOFields`: the fields every PPO-style run shares (also
  :class:`learners.ppo_lifecycle.LifecycleConfig`), validated by :func:`check_optimisation`;
- :class:`PGConfig`: one frozen config for REINFORCE and PPO, and the env it trains in
  (:meth:`PGConfig.env_config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from learners.checks import check_optimisation
from learners.common import check_logger
from learners.sets import DataConfig as PGDataConfig
from trackenv.envs import functional as core
from trackenv.policy.covariance_network import CovarianceNetConfig

__all__ = ["CREDITS", "PGDataConfig", "PPOFields", "PGConfig", "check_optimisation"]

CREDITS = ("frame", "detection")
_LINK_FIELDS = ("latency_ms", "jitter_ms", "packet_loss", "loss_model", "burst_length")


@dataclass(frozen=True)
class PPOFields:
    """The fields every PPO-style run shares (:class:`PGConfig`,
    :class:`learners.ppo_lifecycle.LifecycleConfig`), validated by :func:`check_optimisation`."""

    num_envs: int = 16
    """``B``, environments side by side."""
    frames_per_env: int = 10
    """Steps per environment per iteration (one batch of ``B * frames_per_env`` frames)."""
    iterations: int = 20
    """Collected batches."""
    value_hidden: tuple[int, ...] = (64, 64)
    """Widths of the critic's hidden layers."""
    lr: float = 3e-4
    """Adam learning rate of the policy."""
    value_lr: float = 1e-3
    """Adam learning rate of the critic."""
    epochs: int = 4
    """PPO passes over each batch."""
    minibatch: int = 40
    """Frames (``B x T`` entries) per minibatch."""
    clip_epsilon: float = 0.2
    """PPO ratio clip."""
    entropy_coef: float = 0.0
    """Entropy bonus weight (0: none)."""
    critic_coef: float = 1.0
    """Weight of the critic's squared error."""
    grad_clip: float = 1.0
    """Gradient norm clip."""
    eval_every: int = 5
    """Iterations between held-out evaluations (the best one is kept)."""
    seed: int = 0
    """Seed of the network, the episodes and the actions."""
    checkpoint: str = ""
    """The shipped policy file ``--ship`` updates (empty: none)."""
    threads: int = 1
    """Torch threads."""
    progress: bool = True
    """Show a progress bar."""
    collector: str = "local"
    """``local`` or ``ray`` with ``collector_workers`` env workers (:mod:`learners.ray_collect`)."""
    collector_workers: int = 1
    """Env workers (dividing ``num_envs``)."""
    logger: str = "csv"
    """The curve's TorchRL logger (:func:`learners.common.make_logger`: ``csv`` or
    ``tensorboard``) under ``out_dir/metrics/``."""


@dataclass(frozen=True)
class PGConfig(PPOFields):
    """One REINFORCE or PPO run.

    Env: ``num_envs`` (``B``) environments of ``window`` frames, ``action_scale``, reward gate
    ``gate``. Collection: ``frames_per_env`` steps per environment per iteration (one batch of
    ``B * frames_per_env`` frames), ``iterations`` batches. Policy: ``net`` (ignored when
    ``init_policy`` names a policy file, whose network and ``action_scale`` are used),
    ``init_std`` (initial ``exp(log_std)``), ``distribution``. Value: ``value_hidden``,
    ``time_scale``. ``credit``: ``"frame"`` or ``"detection"`` (module docstring), the latter
    with the env's ``detection_reward`` (``"error"`` or ``"iou"``). Returns
    (``frame`` credit): ``gamma``, ``lmbda`` (REINFORCE uses ``lmbda = 1``: Monte-Carlo
    returns minus the value baseline). Updates: ``lr`` (policy), ``value_lr``, ``epochs``
    and ``minibatch`` (PPO passes over each batch), ``clip_epsilon``, ``entropy_coef``
    (0: no entropy bonus), ``critic_coef``, ``grad_clip``. ``eval_every``: iterations between
    held-out AMOTA evaluations (the best one is kept). ``collector``: ``"local"`` or
    ``"ray"`` with ``collector_workers`` env workers (:mod:`learners.ray_collect`). ``link``:
    the V2V link of the training env and of the held-out evaluation (``EnvConfig``'s
    ``latency_ms``, ``jitter_ms``, ``packet_loss``, ``loss_model``, ``burst_length``; drawn with
    ``seed``; empty: a perfect link). ``logger``: the TorchRL logger of the curve
    (:func:`learners.common.make_logger`: ``csv`` or ``tensorboard``, into ``out_dir/metrics``).
    """

    algorithm: str = "ppo"
    data: PGDataConfig = field(default_factory=PGDataConfig)
    net: CovarianceNetConfig = field(default_factory=CovarianceNetConfig)
    init_policy: str = ""
    preset: str = "dmstrack"
    action_scale: float = 2.0
    window: int = 10
    gate: float = 2.0
    init_std: float = 0.3
    distribution: str = "tanh_normal"
    time_scale: float = 10.0
    credit: str = "frame"
    detection_reward: str = "error"
    gamma: float = 0.95
    lmbda: float = 0.95
    protocol: str = "reference"
    out_dir: str = "runs/ppo"
    link: dict = field(default_factory=dict)

    def __post_init__(self):
        check_logger(self.logger, "logger")
        unknown = sorted(set(self.link) - set(_LINK_FIELDS))
        if unknown:
            raise ValueError(f"link: unknown fields {unknown}; expected some of {_LINK_FIELDS}")
        check_optimisation(self)
        if self.credit not in CREDITS:
            raise ValueError(f"credit must be one of {CREDITS}, got {self.credit!r}")
        if self.detection_reward not in ("error", "iou"):
            raise ValueError(f"detection_reward must be 'error' or 'iou', got "
                             f"{self.detection_reward!r}")
        if self.algorithm not in ("ppo", "reinforce"):
            raise ValueError(f"algorithm must be 'ppo' or 'reinforce', got {self.algorithm!r}")
        if self.num_envs < 1 or self.frames_per_env < 1 or self.iterations < 0:
            raise ValueError(f"need num_envs >= 1, frames_per_env >= 1, iterations >= 0 "
                             f"({self.num_envs}, {self.frames_per_env}, {self.iterations})")
        # each iteration starts fresh episodes: a window longer than a batch would be cut
        if (self.window < 1 or self.frames_per_env % self.window or not self.gate > 0
                or not self.action_scale > 0):
            raise ValueError(f"need window >= 1 dividing frames_per_env, gate > 0, action_scale"
                             f" > 0 ({self.window}, {self.frames_per_env}, {self.gate},"
                             f" {self.action_scale})")
        if not (0 < self.gamma <= 1 and 0 <= self.lmbda <= 1):
            raise ValueError(f"need 0 < gamma <= 1 and 0 <= lmbda <= 1 ({self.gamma}, "
                             f"{self.lmbda})")
        if not (self.init_std > 0 and self.time_scale > 0):
            raise ValueError(f"need init_std > 0 and time_scale > 0 ({self.init_std}, "
                             f"{self.time_scale})")
        self.env_config()  # the env's own bounds (action_scale, gate, the link) up front

    def env_config(self, action_scale: float | None = None) -> core.EnvConfig:
        return core.EnvConfig(preset=self.preset, window=self.window, gate=self.gate,
                              action_scale=self.action_scale if action_scale is None
                              else action_scale,
                              detection_reward=self.detection_reward
                              if self.credit == "detection" else None,
                              link_seed=self.seed, **self.link)
