"""Learner utilities shared by every learner (supervised, REINFORCE, PPO).

- :func:`atomic_torch_save` / :func:`atomic_write_text`: write to ``path.tmp`` then
  ``os.replace``, so an interrupted run never leaves a half-written file;
- :func:`save_checkpoint` / :func:`load_checkpoint`: the whole training state (modules,
  optimisers, epoch, history, RNG states, anything else) in one file, for ``--resume``, read
  with ``weights_only=True`` (a checkpoint never runs code); :func:`resume_checkpoint` says
  when there is nothing to resume and refuses another learner's or network's file;
- :func:`ship_policy`: the best policy copied to a shipped ``checkpoints/*.pt`` only on
  ``--ship``;
- :class:`RunLog`: one record per epoch, rewritten as JSON and CSV after every record, and
  logged through a TorchRL logger (:func:`make_logger`: ``csv`` by default, ``tensorboard``)
  into ``out_dir/metrics/``;
- :func:`plot_learning_curve`: a PNG of chosen history columns (matplotlib, Agg backend);
- :func:`progress`: a tqdm progress bar that can be switched off;
- :func:`seed_everything`: seeds passed in, never read from globals.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import random
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from trackenv.policy.policy_files import describe_load_error

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_torch_save",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint",
    "resume_checkpoint",
    "ship_policy",
    "is_shipped",
    "reseed_iteration",
    "set_fields",
    "set_item",
    "add_learner_arguments",
    "learner_overrides",
    "rng_state",
    "set_rng_state",
    "seed_everything",
    "RunLog",
    "LOGGERS",
    "LOGGER_DIR",
    "check_logger",
    "make_logger",
    "plot_learning_curve",
    "progress",
]

CHECKPOINT_FORMAT = "trackenv.learner_checkpoint/2"  # /1 held pickled numpy state


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (``path.tmp``, fsync, ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(obj: Any, path) -> None:
    """``torch.save(obj)`` to ``path`` atomically."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def rng_state() -> dict:
    """The states of Python's, numpy's and torch's global generators (for exact resume), as
    tensors and plain types so that ``torch.load(..., weights_only=True)`` reads them."""
    version, mt, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"python": (version, torch.tensor(mt, dtype=torch.int64), gauss),
            "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss),
                      float(cached)),
            "torch": torch.get_rng_state()}


def set_rng_state(state: Mapping) -> None:
    """Restore what :func:`rng_state` returned."""
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(int(v) for v in mt.tolist()), gauss))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators with ``seed``."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def save_checkpoint(
    path,
    *,
    epoch: int,
    modules: Mapping[str, torch.nn.Module],
    optimizers: Mapping[str, torch.optim.Optimizer] | None = None,
    history: Sequence[Mapping] = (),
    extra: Mapping[str, Any] | None = None,
    identity: Mapping[str, Any] | None = None,
    settings: Mapping[str, Any] | None = None,
) -> None:
    """Write the training state after ``epoch`` epochs to ``path`` atomically.

    ``modules``/``optimizers``: named objects whose ``state_dict`` is saved; ``history``: the
    per-epoch records; ``extra``: anything else made of tensors and plain types (best score,
    config, ...). ``identity`` (learner name, network config) must match on resume;
    ``settings`` (learning rates, seed) are compared on resume and a change is reported. The
    global RNG states are saved too, so a resumed run draws the same numbers as an
    uninterrupted one. Everything loads with ``torch.load(..., weights_only=True)``.
    """
    if epoch < 0:
        raise ValueError(f"epoch must be >= 0, got {epoch}")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "identity": dict(identity or {}),
        "settings": dict(settings or {}),
        "modules": {k: m.state_dict() for k, m in modules.items()},
        "optimizers": {k: o.state_dict() for k, o in (optimizers or {}).items()},
        "history": [dict(r) for r in history],
        "rng": rng_state(),
        "extra": dict(extra or {}),
    }
    atomic_torch_save(payload, path)


def read_checkpoint(path) -> dict:
    """The payload of a learner checkpoint, loaded with ``weights_only=True`` (no code runs);
    anything else (a pickled object, a truncated, empty or foreign file) raises ``ValueError``
    ``not a trackenv checkpoint: FILE (why)``."""
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (FileNotFoundError, IsADirectoryError, PermissionError):
        raise
    except Exception as exc:  # torch.load raises many kinds on a broken or foreign file
        why = describe_load_error(exc)
        raise ValueError(f"not a trackenv checkpoint: {path} ({why})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"not a trackenv checkpoint: {path} (format {found!r}, expected "
                         f"{CHECKPOINT_FORMAT!r})")
    return payload


def load_checkpoint(
    path,
    *,
    modules: Mapping[str, torch.nn.Module],
    optimizers: Mapping[str, torch.optim.Optimizer] | None = None,
    restore_rng: bool = True,
    identity: Mapping[str, Any] | None = None,
    settings: Mapping[str, Any] | None = None,
    warn=None,
) -> dict:
    """Load what :func:`save_checkpoint` wrote into ``modules``/``optimizers`` (in place).

    A checkpoint whose ``identity`` differs (another learner, another network) is refused; a
    changed ``settings`` value is reported through ``warn`` (default: a line on stderr) and the
    new one applies (the optimisers keep the learning rates they were built with). Returns the
    payload (``epoch``, ``history``, ``extra``, ...). A missing name is an error.
    """
    payload = read_checkpoint(path)
    for key, want in (identity or {}).items():
        got = payload["identity"].get(key)
        if got != want:
            raise ValueError(f"{path}: a checkpoint of another {key} ({got!r}), this run is "
                             f"{want!r}; use another --out-dir")
    warn = warn or (lambda line: print(line, file=sys.stderr))
    for key, want in (settings or {}).items():
        got = payload["settings"].get(key)
        if got != want:
            warn(f"{path}: resuming with {key} changed from {got!r} to {want!r}")
    for kind, objs in (("modules", modules), ("optimizers", optimizers or {})):
        for name, obj in objs.items():
            if name not in payload[kind]:
                raise ValueError(f"{path}: no {kind[:-1]} named {name!r} in the checkpoint")
            lrs = [g.get("lr") for g in getattr(obj, "param_groups", ())]
            try:
                obj.load_state_dict(payload[kind][name])
            except (RuntimeError, ValueError, KeyError) as exc:
                raise ValueError(f"not a trackenv checkpoint: {path} ({kind[:-1]} {name!r} "
                                 f"does not fit: {describe_load_error(exc)})") from None
            for group, lr in zip(getattr(obj, "param_groups", ()), lrs, strict=True):
                group["lr"] = lr
    if restore_rng:
        set_rng_state(payload["rng"])
    return payload


def resume_checkpoint(out_dir, *, resume: bool, warn=None, **kwargs) -> dict | None:
    """``out_dir/last.pt`` loaded by :func:`load_checkpoint` (``kwargs``) when ``resume``;
    None (and a line through ``warn``, default stderr) when there is none to resume."""
    path = Path(out_dir) / "last.pt"
    if not resume:
        return None
    if not path.is_file():
        (warn or (lambda line: print(line, file=sys.stderr)))(
            f"--resume: no checkpoint {path}; starting a fresh run")
        return None
    return load_checkpoint(path, warn=warn, **kwargs)


def reseed_iteration(env, seed: int, iteration: int, *, rng: Mapping | None = None) -> None:
    """Seed ``env`` (torchrl ``set_seed``) from ``(seed, iteration)`` alone before the batch of
    ``iteration`` is collected: its episodes do not depend on whether the run was resumed.
    ``rng``: a checkpoint's global generator states, restored here on a resumed run's first
    iteration (after the collector is built, which may draw)."""
    if env is not None:  # None: the collector's workers seed themselves per (re)start
        env.set_seed(seed * 100_003 + iteration, static_seed=True)
    if rng is not None:
        set_rng_state(rng)


def log_warnings(metrics: Mapping, log, what: str) -> int:
    """Log each line of an evaluation result's ``warnings``
    (:mod:`trackenv.metrics.result_checks`: unranked or tied scores, another class, missing
    output) as ``warning (WHAT): ...``; returns how many (a log record's ``val_warnings``)."""
    lines = metrics.get("warnings", ())
    for line in lines:
        log(f"warning ({what}): {line}")
    return len(lines)


def add_learner_arguments(parser, config_class: str) -> None:
    """The options every learner takes: ``--config``, ``--set``, ``--resume``, ``--out-dir``,
    ``--no-progress``, ``--ship`` (see :func:`learner_overrides`, :func:`set_fields`)."""
    parser.add_argument("--config", required=True, help=f"YAML file ({config_class})")
    parser.add_argument("--set", nargs="*", default=(), metavar="KEY=VALUE",
                        help="override config fields (dotted keys for nested ones, e.g."
                             " net.hidden=[32]; VALUE read as YAML)")
    parser.add_argument("--resume", action="store_true", help="continue from out_dir/last.pt")
    parser.add_argument("--out-dir", default="", help="override out_dir")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--ship", action="store_true",
                        help="copy the best policy to the config's shipped checkpoint (without"
                             " it a run writes only under out_dir)")


def learner_overrides(args) -> dict:
    """Config fields replaced by :func:`add_learner_arguments`' options."""
    changes: dict[str, Any] = {"out_dir": args.out_dir} if args.out_dir else {}
    if args.no_progress:
        changes["progress"] = False
    return changes


def set_item(fields: dict, item: str) -> None:
    """Apply one ``--set KEY=VALUE`` to a config's nested field dict: ``KEY`` a field or a
    dotted path to a nested one (``net.hidden``), ``VALUE`` read as YAML; only the named field
    changes (the rest of a section is kept)."""
    key, sep, value = item.partition("=")
    if not sep or not key:
        raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
    node, parts = fields, key.split(".")
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            raise ValueError(f"--set {item}: {part!r} is not a config section")
        node = node[part]
    if parts[-1] not in node:
        raise ValueError(f"--set {item}: no config field {parts[-1]!r}")
    try:
        node[parts[-1]] = yaml.safe_load(value) if value else ""
    except yaml.YAMLError as exc:
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ValueError(f"--set {item}: the value {value!r} is not valid YAML ({problem}); quote"
                         " a string, write a list as [a, b]") from None


def set_fields(config, items: Sequence[str]):
    """``config`` (a frozen dataclass) with ``--set KEY=VALUE`` fields replaced
    (:func:`set_item`: dotted keys reach nested fields)."""
    from trackenv.config_io import from_dict, to_dict

    if not items:
        return config
    fields = to_dict(config)
    for item in items:
        set_item(fields, item)
    return from_dict(type(config), fields, where="--set")


SHIPPED_DIR = Path(__file__).resolve().parents[1] / "checkpoints"


def is_shipped(path) -> bool:
    """Whether ``path`` lies in the repository's shipped ``checkpoints/`` folder."""
    return Path(path).resolve().is_relative_to(SHIPPED_DIR)


def ship_policy(best, target, *, ship: bool, log=print, extra=None) -> bool:
    """Copy the policy file ``best`` to the shipped checkpoint ``target`` only when ``ship``
    (``--ship``); otherwise say how. ``extra`` entries are added to the copy. Returns whether
    it was copied."""
    best = Path(best)
    if not target or not best.is_file():
        return False
    if not ship:
        log(f"best policy in {best}; not updating the shipped {target} (pass --ship to)")
        return False
    payload = torch.load(best, map_location="cpu", weights_only=True)
    atomic_torch_save({**payload, **(extra or {})}, target)
    log(f"updated the shipped {target} from {best}")
    return True


def _csv_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return v


LOGGERS = ("csv", "tensorboard")
LOGGER_DIR = "metrics"  # the TorchRL logger's experiment folder under a run's out folder


def check_logger(kind: str, where: str) -> None:
    """``kind`` must be one of :data:`LOGGERS` (``where`` names the config field)."""
    if kind not in LOGGERS:
        raise ValueError(f"{where} must be one of {LOGGERS} ({kind!r})")


def make_logger(kind: str, out_dir):
    """A ``torchrl.record.loggers`` logger writing under ``out_dir/metrics/``: ``"csv"``
    (:class:`AtomicCSVLogger`, ``scalars/<name>.csv`` with ``step,value`` lines, each file
    rewritten atomically) or ``"tensorboard"`` (``TensorboardLogger``'s event file; needs the
    ``tensorboard`` package)."""
    check_logger(kind, "logger")
    if kind == "csv":
        return _atomic_csv_logger()(LOGGER_DIR, log_dir=str(out_dir))
    from torchrl.record.loggers.tensorboard import TensorboardLogger, _has_tb

    if not _has_tb:
        raise ValueError("logger: tensorboard needs the tensorboard package (pip install"
                         " tensorboard), or use logger: csv")
    return TensorboardLogger(LOGGER_DIR, log_dir=str(out_dir))


@functools.cache
def _atomic_csv_logger():
    """``AtomicCSVLogger``, built on first use (torchrl imports in ~2 s)."""
    from torchrl.record.loggers.csv import CSVExperiment, CSVLogger

    class AtomicCSVExperiment(CSVExperiment):
        """CSVExperiment whose scalar files are rewritten whole and atomically (the learners'
        safety rule) instead of appended."""

        def add_scalar(self, name: str, value: float, global_step: int | None = None):
            step = len(self.scalars[name]) if global_step is None else global_step
            self.scalars[name].append((step, float(value)))
            lines = "".join(f"{s},{v}\n" for s, v in self.scalars[name])
            atomic_write_text(Path(self.log_dir) / "scalars" / f"{name}.csv", lines)

    class AtomicCSVLogger(CSVLogger):
        """``torchrl.record.loggers.csv.CSVLogger`` writing through :func:`atomic_write_text`;
        its files hold what was logged since it was made (``rewrites``)."""

        rewrites = True

        def _create_experiment(self):
            return AtomicCSVExperiment(str(Path(self.log_dir) / self.exp_name))

    return AtomicCSVLogger


class RunLog:
    """Per-epoch records written as ``<stem>.json`` (a list) and ``<stem>.csv`` after each one,
    and, with a ``logger`` (:func:`make_logger`), every finite number of a record logged as a
    scalar at step ``record[step]`` (named ``record[group]/key`` when ``group`` is given and the
    record has it). Records given at construction (a resumed run's history) are logged again to
    a logger that rewrites its files (the CSV one), so they hold exactly the checkpoint's
    history; TensorBoard appends a new event file per (resumed) run.

    Only scalar values (numbers, strings, booleans) go to the CSV; the JSON keeps everything.
    Fractions stay fractions (AMOTA 0.43, not 43 %).
    """

    def __init__(self, stem, records: Iterable[Mapping] = (), *, logger=None,
                 step: str = "epoch", group: str | None = None):
        self.stem = Path(stem)
        self.records: list[dict] = [dict(r) for r in records]
        self.logger, self.step, self.group = logger, step, group
        if getattr(logger, "rewrites", False):
            for r in self.records:
                self._log(r)

    def _log(self, record: Mapping) -> None:
        if self.logger is None:
            return
        step = record.get(self.step)
        prefix = f"{record[self.group]}/" if self.group and self.group in record else ""
        for key, value in record.items():
            if (key not in (self.step, self.group) and isinstance(value, int | float)
                    and not isinstance(value, bool) and math.isfinite(value)):
                self.logger.log_scalar(prefix + key, float(value), step=step)
        self.logger.flush()

    def append(self, record: Mapping) -> None:
        """Add one record, rewrite both files and log it."""
        self.records.append(dict(record))
        self.write()
        self._log(record)

    def close(self) -> None:
        """Flush and close the logger (the end of a run)."""
        if self.logger is not None:
            self.logger.shutdown()

    def write(self) -> None:
        """Rewrite ``<stem>.json`` and ``<stem>.csv`` atomically."""
        atomic_write_text(self.stem.with_suffix(".json"),
                          json.dumps(self.records, indent=1, default=float) + "\n")
        keys: list[str] = []
        for r in self.records:
            keys += [k for k, v in r.items()
                     if k not in keys and isinstance(v, int | float | str | bool)]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        for r in self.records:
            writer.writerow({k: _csv_value(r.get(k, "")) for k in keys})
        atomic_write_text(self.stem.with_suffix(".csv"), buf.getvalue())


def plot_learning_curve(
    history: Sequence[Mapping],
    path,
    *,
    x: str = "epoch",
    panels: Sequence[Sequence[str]] = (("train_loss",), ("val_amota",)),
    title: str = "",
) -> None:
    """One PNG with a panel per group of history columns against ``x`` (missing keys skipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), squeeze=False)
    for ax, keys in zip(axes[0], panels, strict=True):
        for key in keys:
            pts = [(r[x], r[key]) for r in history
                   if x in r and isinstance(r.get(key), int | float)]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, marker="o", label=key)
        ax.set_xlabel(x)
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def progress(iterable: Iterable, *, total: int | None = None, desc: str = "",
             enabled: bool = True):
    """``tqdm(iterable)`` when ``enabled`` (to stderr, updated at most 2 times a second)."""
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, mininterval=0.5, leave=False, dynamic_ncols=True)
