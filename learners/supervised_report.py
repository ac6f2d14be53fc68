"""The supervised learner's report: the constant, oracle and learned covariance on the reported
(test) split under both protocols (``python -m learners.supervised --report POLICY``)."""

from __future__ import annotations

from pathlib import Path

import torch

from learners.sets import EvalSet, track_policy
from learners.supervised_config import SupervisedConfig, load_data
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import load_policy, stored_action_scale

__all__ = ["REPORT_KEYS", "report", "print_report"]

REPORT_KEYS = ("AMOTA", "AMOTP", "sAMOTA", "MOTA", "MOTP", "MT", "ML", "IDS", "FRAG", "FP", "FN",
               "Recall", "num_recall_points")


def report(config: SupervisedConfig, policy_path=None, *, data: EvalSet | None = None) -> dict:
    """Metrics on the reported split (V2V4Real ``test_split`` / synthetic test seeds) under
    ``reference`` and ``strict``: ``{"constant": ..., "learned": ..., "oracle": ...}``
    (``learned`` when ``policy_path`` is given, ``oracle`` when the data carries the true
    noise). Reads the test split: log each read (docs/notes)."""
    test = data if data is not None else load_data(config, test=True)[2]
    runs = {"constant": (None, config.action_scale, (), False)}
    if test.oracle is not None:
        runs["oracle"] = (None, config.action_scale, (), True)
    if policy_path is not None:
        payload = torch.load(Path(policy_path), map_location="cpu", weights_only=True)
        runs["learned"] = (load_policy(policy_path).eval(), stored_action_scale(policy_path),
                           tuple(payload.get("blank_inputs", ())), False)
    rows: dict[str, dict] = {}
    for name, (net, scale, blank, oracle) in runs.items():
        tables = track_policy(test, net, config=config.env_config(scale), oracle=oracle,
                              blank=blank)
        rows[name] = {p: {**{k: m[k] for k in REPORT_KEYS}, "warnings": m["warnings"]} for p, m in (
            (p, evaluate(tables, test.labels, list(test.seqmap), protocol=p))
            for p in ("reference", "strict"))}
    return rows


def print_report(rows: dict) -> None:
    for name, row in rows.items():
        print(f"{name:9s} " + "  ".join(
            f"{proto} AMOTA {m['AMOTA']:.4f} MOTA {m['MOTA']:.4f} recall {m['Recall']:.4f}"
            for proto, m in row.items()))
