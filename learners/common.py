"""Learner utilities shared by every learner (supervised, REINFORCE, PPO).

- :func:`atomic_torch_save` / :func:`atomic_write_text`: write to ``path.tmp`` then
  ``os.replace``, so an interrupted run never leaves a half-written file;
- :func:`save_checkpoint` / :func:`load_checkpoint`: the whole training state (modules,
  optimisers, epoch, history, RNG states, anything else) in one file, for ``--resume``;
- :class:`RunLog`: one record per epoch, rewritten as JSON and CSV after every record;
- :func:`plot_learning_curve`: a PNG of chosen history columns (matplotlib, Agg backend);
- :func:`progress`: a tqdm progress bar that can be switched off;
- :func:`seed_everything`: seeds passed in, never read from globals.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import random
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_torch_save",
    "save_checkpoint",
    "load_checkpoint",
    "rng_state",
    "set_rng_state",
    "seed_everything",
    "RunLog",
    "plot_learning_curve",
    "progress",
]

CHECKPOINT_FORMAT = "trackenv.learner_checkpoint/1"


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
    """The states of Python's, numpy's and torch's global generators (for exact resume)."""
    return {"python": random.getstate(), "numpy": np.random.get_state(),
            "torch": torch.get_rng_state()}


def set_rng_state(state: Mapping) -> None:
    """Restore what :func:`rng_state` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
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
) -> None:
    """Write the training state after ``epoch`` epochs to ``path`` atomically.

    ``modules``/``optimizers``: named objects whose ``state_dict`` is saved; ``history``: the
    per-epoch records; ``extra``: anything else picklable (best score, config, ...). The global
    RNG states are saved too, so a resumed run draws the same numbers as an uninterrupted one.
    """
    if epoch < 0:
        raise ValueError(f"epoch must be >= 0, got {epoch}")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "modules": {k: m.state_dict() for k, m in modules.items()},
        "optimizers": {k: o.state_dict() for k, o in (optimizers or {}).items()},
        "history": [dict(r) for r in history],
        "rng": rng_state(),
        "extra": dict(extra or {}),
    }
    atomic_torch_save(payload, path)


def load_checkpoint(
    path,
    *,
    modules: Mapping[str, torch.nn.Module],
    optimizers: Mapping[str, torch.optim.Optimizer] | None = None,
    restore_rng: bool = True,
) -> dict:
    """Load what :func:`save_checkpoint` wrote into ``modules``/``optimizers`` (in place).

    Returns the payload (``epoch``, ``history``, ``extra``, ...). A missing name is an error.
    """
    payload = torch.load(Path(path), map_location="cpu", weights_only=False)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a trackenv learner checkpoint")
    for kind, objs in (("modules", modules), ("optimizers", optimizers or {})):
        for name, obj in objs.items():
            if name not in payload[kind]:
                raise ValueError(f"{path}: no {kind[:-1]} named {name!r} in the checkpoint")
            obj.load_state_dict(payload[kind][name])
    if restore_rng:
        set_rng_state(payload["rng"])
    return payload


def _csv_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return v


class RunLog:
    """Per-epoch records written as ``<stem>.json`` (a list) and ``<stem>.csv`` after each one.

    Only scalar values (numbers, strings, booleans) go to the CSV; the JSON keeps everything.
    """

    def __init__(self, stem, records: Iterable[Mapping] = ()):
        self.stem = Path(stem)
        self.records: list[dict] = [dict(r) for r in records]

    def append(self, record: Mapping) -> None:
        """Add one record and rewrite both files."""
        self.records.append(dict(record))
        self.write()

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
