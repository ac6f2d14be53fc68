"""The checks of numbers every learner's config and command line share: each numeric field a
finite number of its type, seeds and counts in range, an override validated before a run's
folder is touched (a ``ValueError`` naming the field and its value)."""

from __future__ import annotations

import dataclasses
import math
import typing

from learners.ray_collect import COLLECTORS

__all__ = ["MAX_SEED", "MAX_COUNT", "check_numbers", "check_count", "check_optimisation"]

MAX_SEED = 2**32 - 1  # seeds: numpy, torch and the per-iteration reseeding stay in range
MAX_COUNT = 2**31 - 1  # any count (iterations, epochs, sizes): past it a value is a typo
MAX_THREADS = 1024  # torch threads of a learner


def check_numbers(config) -> None:
    """Every ``int`` / ``float`` field of the dataclass ``config`` (nested dataclasses are
    checked by their own): a finite number of its type (a bool or a string refused), at most
    :data:`MAX_COUNT` in size; ``seed`` and ``*_seed`` fields in ``[0, MAX_SEED]``, ``threads``
    in ``[1, MAX_THREADS]``."""
    name = type(config).__name__
    hints = typing.get_type_hints(type(config))
    for field in dataclasses.fields(config):
        kind, value = hints[field.name], getattr(config, field.name)
        if kind not in (int, float):
            continue
        if (isinstance(value, bool) or not isinstance(value, int if kind is int else int | float)
                or not math.isfinite(value)):
            what = "an integer" if kind is int else "a finite number"
            raise ValueError(f"{name}.{field.name} must be {what} ({value!r})")
        if (field.name == "seed" or field.name.endswith("_seed")) and not 0 <= value <= MAX_SEED:
            raise ValueError(f"{name}.{field.name} must lie in [0, {MAX_SEED}] ({value!r})")
        if kind is int and abs(value) > MAX_COUNT and not field.name.endswith("seed"):
            raise ValueError(f"{name}.{field.name} must be at most {MAX_COUNT} in size ({value!r})")
        if field.name == "threads" and not 1 <= value <= MAX_THREADS:
            raise ValueError(f"{name}.threads must lie in [1, {MAX_THREADS}] ({value!r})")


def check_count(flag: str, value, low: int = 0) -> int:
    """A command-line count override (``--iterations``, ``--epochs``): an integer in
    ``[low, MAX_COUNT]``, checked before a run writes anything."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= MAX_COUNT:
        raise ValueError(f"{flag} must be an integer in [{low}, {MAX_COUNT}] ({value!r})")
    return value


def check_optimisation(config) -> None:
    """The fields every PPO-style config shares (:class:`learners.pg_common.PGConfig`,
    :class:`learners.ppo_lifecycle.LifecycleConfig`): :func:`check_numbers`, the collector,
    learning rates, gradient clip, epochs / minibatch / evaluation period, clip and loss
    weights, critic widths; a ``ValueError`` naming the field and its value."""
    check_numbers(config)
    name = type(config).__name__
    if config.collector not in COLLECTORS or config.collector_workers < 1 \
            or config.num_envs % config.collector_workers:
        raise ValueError(f"{name}: need collector in {COLLECTORS} and collector_workers >= 1"
                         f" dividing num_envs ({config.collector!r}, {config.collector_workers},"
                         f" {config.num_envs})")
    for field_name in ("lr", "value_lr", "grad_clip"):
        value = getattr(config, field_name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}.{field_name} must be > 0 ({value})")
    if config.epochs < 1 or config.minibatch < 1 or config.eval_every < 1:
        raise ValueError(f"{name}: need epochs, minibatch, eval_every >= 1 ({config.epochs},"
                         f" {config.minibatch}, {config.eval_every})")
    if not (0 < config.clip_epsilon < 1) or config.entropy_coef < 0 or config.critic_coef < 0:
        raise ValueError(f"{name}: need 0 < clip_epsilon < 1, entropy_coef >= 0, critic_coef"
                         f" >= 0 ({config.clip_epsilon}, {config.entropy_coef},"
                         f" {config.critic_coef})")
    if any(h < 1 for h in config.value_hidden):
        raise ValueError(f"{name}.value_hidden widths must be >= 1 ({config.value_hidden})")
