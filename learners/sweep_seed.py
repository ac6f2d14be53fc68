"""One seed of a ``trackenv sweep``: the learner a config names, trained into its own folder,
and its chosen policy's metrics on the test split (``reference`` and ``strict``).

Which learner (:func:`infer_learner`): a config with ``algorithm: ppo | reinforce`` is a
policy-gradient run (:class:`learners.pg_config.PGConfig`); otherwise the one of
:class:`learners.supervised.SupervisedConfig` / :class:`learners.existence.ExistenceConfig`
that the file loads into (the two schemas share no required key, so exactly one fits; a file
both or neither load into is refused).

Each seed's config (:func:`seed_config`) is the file with ``--set`` overrides (``key=value``,
dotted keys reach nested fields: ``data.synth_frames=40``), ``seed`` set, and every path it writes
moved into the seed's folder: ``out_dir`` (PPO / REINFORCE / supervised: ``last.pt``,
``best_policy.pt``, ``log.json``, ...; existence: its log) and ``out`` (existence: the JSON
checkpoint, same file name); ``checkpoint`` (the copy of the shipped policy) is cleared.
:func:`train_seed` runs the learner's public training function with ``resume`` (PPO / REINFORCE
``run``, supervised ``train``: a rerun continues from ``last.pt``; the existence fit is redone, it
is deterministic). :func:`evaluate_on_test` evaluates the chosen policy (``best_policy.pt``: the
held-out choice of the learner) or the fitted existence model on the split that is only reported:
the PG config's ``test`` set (synthetic test seeds / ``data.test_split``), the supervised config's
``test_detections`` / synthetic test seeds, and for existence the ``test`` siblings of the
``train`` folders of the V2V4Real layout (``.../train/ego`` -> ``.../test/ego``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from learners.common import atomic_write_text, set_item
from trackenv.config_io import from_dict, read_mapping, to_dict
from trackenv.metrics import evaluate
from trackenv.metrics.recall_sweep import COUNT_KEYS, FRACTION_KEYS
from trackenv.metrics.result_checks import CHECK_KEYS

__all__ = ["LEARNERS", "PROTOCOLS", "SWEEP_OWNED", "infer_learner", "seed_config", "train_seed",
           "sibling_test_folder", "evaluate_on_test"]

LEARNERS = ("ppo", "reinforce", "supervised", "existence")
PROTOCOLS = ("reference", "strict")
SWEEP_OWNED = ("seed", "out_dir", "out", "checkpoint", "progress")  # not settable by --set


def _schemas() -> dict[str, type]:
    from learners.existence import ExistenceConfig
    from learners.pg_common import PGConfig
    from learners.supervised import SupervisedConfig

    return {"pg": PGConfig, "supervised": SupervisedConfig, "existence": ExistenceConfig}


def infer_learner(raw: dict, where: str) -> str:
    """``ppo`` / ``reinforce`` (the ``algorithm`` key), ``supervised`` or ``existence`` (the
    schema the mapping loads into); errors name ``where``."""
    if "algorithm" in raw:
        if raw["algorithm"] not in ("ppo", "reinforce"):
            raise ValueError(f"{where}: algorithm must be ppo or reinforce "
                             f"({raw['algorithm']!r})")
        return raw["algorithm"]
    fits, errors = [], []
    for name in ("supervised", "existence"):
        try:
            from_dict(_schemas()[name], raw, where=where)
            fits.append(name)
        except (TypeError, ValueError) as exc:
            errors.append(f"not {name}: {exc}")
    if len(fits) != 1:
        raise ValueError(f"{where}: names no single learner (an 'algorithm' key for ppo /"
                         f" reinforce, else a supervised or existence config): "
                         + ("; ".join(errors) if not fits else f"fits {fits}"))
    return fits[0]


def _apply_set(fields: dict, item: str) -> None:
    if item.partition("=")[0].split(".")[0] in SWEEP_OWNED:
        raise ValueError(f"--set {item.partition('=')[0]}: the sweep sets"
                         f" {', '.join(SWEEP_OWNED)} itself")
    set_item(fields, item)


def seed_config(path, sets, seed: int, folder) -> tuple[str, Any]:
    """``(learner, config)`` of seed ``seed`` writing into ``folder`` (module docstring)."""
    raw = read_mapping(path)
    learner = infer_learner(raw, str(path))
    cls = _schemas()["pg" if learner in ("ppo", "reinforce") else learner]
    fields = to_dict(from_dict(cls, raw, where=str(path)))
    for item in sets:
        _apply_set(fields, item)
    fields["seed"] = int(seed)
    if learner == "existence":
        fields["out"] = str(Path(folder) / Path(fields["out"] or "existence.json").name)
        fields.update(out_dir=str(folder), progress=False)
    else:
        fields.update(out_dir=str(folder), checkpoint="", progress=False)
    return learner, from_dict(cls, fields, where=f"{path} (with --set)")


def train_seed(learner: str, config, *, log=print) -> dict:
    """Train (resuming from ``last.pt`` where the learner has one); ``{"chosen": ...}``: the
    iteration / epoch the learner chose on held-out data (None for existence)."""
    if learner in ("ppo", "reinforce"):
        from learners.pg_common import run
        from learners.ppo import PPOUpdate
        from learners.reinforce import reinforce_update

        update = PPOUpdate() if learner == "ppo" else reinforce_update
        summary = run(config, update, resume=True, log=log)
        return {"chosen": summary["best"]["iteration"]}
    if learner == "supervised":
        from learners.supervised import train

        return {"chosen": train(config, resume=True, log=log)["best_epoch"]}
    from learners.existence import run as fit

    atomic_write_text(config.out, json.dumps(fit(config, log=log)) + "\n")
    return {"chosen": None}


def _scalars(metrics: dict) -> dict:
    """The numbers of an evaluation result (fractions, counts, the counts of
    :mod:`trackenv.metrics.result_checks`) and its ``warnings``."""
    keys = FRACTION_KEYS + COUNT_KEYS + tuple(k for k in CHECK_KEYS if k != "warnings")
    return {**{k: float(metrics[k]) for k in keys if k in metrics},
            "warnings": list(metrics.get("warnings", ()))}


def _pg_test(config) -> dict:
    from learners.pg_common import load_sets, track_policy
    from trackenv.policy.covariance_network import load_policy, stored_action_scale

    path = Path(config.out_dir) / "best_policy.pt"
    _, _, test = load_sets(config.data, test=True)
    env_config = config.env_config(stored_action_scale(path))
    tables = track_policy(test, load_policy(path), config=env_config)
    return {p: _scalars(evaluate(tables, test.labels, list(test.seqmap), protocol=p))
            for p in PROTOCOLS}


def _supervised_test(config) -> dict:
    from learners.supervised import report

    return {p: _scalars(m) for p, m in report(config, Path(config.out_dir) /
                                              "best_policy.pt")["learned"].items()}


def sibling_test_folder(folder) -> Path:
    """``ROOT/.../train[/CAV]`` -> ``ROOT/.../test[/CAV]`` (the last ``train`` part)."""
    parts = list(Path(folder).parts)
    if "train" not in parts:
        raise ValueError(f"{folder}: no 'train' folder in the path, so no test split beside it")
    i = len(parts) - 1 - parts[::-1].index("train")
    return Path(*parts[:i], "test", *parts[i + 1:])


def _existence_test(config) -> dict:
    from trackenv.data.v2v4real import load_label_folder, read_seqmap
    from trackenv.envs.tracking_runs import track_sequences
    from trackenv.tracker import TrackerConfig
    from trackenv.tracker.existence_model import load_existence

    labels_dir = sibling_test_folder(config.labels)
    seqmap = read_seqmap(labels_dir / "seqmap.txt")
    params, hidden = load_existence(config.out)
    tracker = TrackerConfig.from_dict({**config.tracker_config().to_dict(), "existence": params,
                                       "existence_hidden": hidden})
    folders = [sibling_test_folder(d) for d in config.detections]
    tables = track_sequences(folders, seqmap, tracker).tables
    labels = load_label_folder(labels_dir, seqmap)
    return {p: _scalars(evaluate(tables, labels, list(seqmap), protocol=p)) for p in PROTOCOLS}


def evaluate_on_test(learner: str, config) -> dict[str, dict]:
    """``{protocol: {metric: value, ..., "warnings": [line, ...]}}`` of the seed's chosen
    policy on the test split."""
    if learner in ("ppo", "reinforce"):
        return _pg_test(config)
    if learner == "supervised":
        return _supervised_test(config)
    return _existence_test(config)
