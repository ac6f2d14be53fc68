"""Which existence model ranks the boxes best? Held-out exploration on the V2V4Real TRAIN split.

Tracks the 32 train sequences once per run (``--overrides`` set the life cycle),
labels every output box a true positive as :func:`learners.existence.tp_labels` does, and
compares existence models on the 2 sequence-wise held-out folds of ``learners/existence.py``
(sequence ``i`` in fold ``i % 2``), reporting ``strict`` / ``reference`` AMOTA, AMOTP, MOTA,
recall and IDS of the held-out sequences pooled (each fold's model scores its own held-out
half). Variants (``--variants``):

- ``base``: the shipped model (14 features, 32x32 tanh MLP, box-wise cross-entropy);
- ``hist``: + causal per-track history features (running mean / max over the track's output
  rows so far of the confidence, the coasting flag and the closeness to an older track, the
  number of rows, the log trace of the ground-plane position covariance);
- ``track`` / ``hist_track``: the track-level loss: the evaluation averages a track's box
  scores over the track and thresholds whole tracks, so the loss is the cross-entropy of the
  track's mean probability against its true-positive fraction, weighted by its rows;
- ``soft``: each row's label is its track's true-positive fraction (soft cross-entropy): the
  evaluation keeps or drops whole tracks, so every row should estimate the whole track's
  fraction, coasting rows included;
- ``smooth``: the base model's logit averaged over the track's rows so far (online);
- ``oracle``: every box scored by its track's true-positive fraction, ties broken at random
  (perfect ranking of the same tracks: the bound of any existence score behind this life
  cycle; without the tie-break the 482 all-true tracks tie at 1.0, and tied top scores inflate
  AMOTA: the recall levels below their share all read the same threshold);
- ``det``: the detection score as track score (the tracker without an existence model);
- ``MODEL@RULE``: an output rule after the model (:func:`post`): ``base@gate0.007`` outputs a
  coasting box only if its probability is >= 0.007, ``base@truegate`` only the true ones,
  ``base@cgate0.95`` those a dedicated coasting-row model keeps (:func:`coasting_gate`),
  ``base@tailcut`` / ``base@killfp1`` the oracle bounds of a terminate decision.

Only the train split is read::

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.existence_explore --variants base hist oracle
    # the synthetic training sequences of configs/existence_synthetic.yaml (trackenv synth first)
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.existence_explore \\
        --config configs/existence_synthetic.yaml --variants base oracle base@tailcut base@killfp1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from learners.existence import (
    ExistenceConfig,
    existence_mlp,
    fit_existence,
    flat_params,
    tp_labels,
)
from trackenv.config_io import load_config
from trackenv.data.v2v4real import load_detection_folders, load_label_folder, read_seqmap
from trackenv.envs.rollout import run_batch
from trackenv.envs.track_data import env_data, pad_detections
from trackenv.metrics import evaluate
from trackenv.policy.actors import actor_config, load_actor
from trackenv.tracker import covariance, existence_features, existence_probability

HIST_NAMES = ("rows", "mean_conf", "max_conf", "mean_coast", "mean_near", "max_near")


def collect(bank: dict, out: dict) -> np.ndarray:
    """Base features, ``log(P_xx + P_zz)``, then the heading-velocity alignment
    ``|cos(ry - atan2(vz, vx))|``-like ``|v . (cos ry, -sin ry)| / |v|`` and ``log(P_vx + P_vz)``
    of every slot ``(B, K, 17)``."""
    phi = existence_features(bank, out["alive"])
    p = covariance(bank)
    ptr = np.log(np.maximum(p[..., 0, 0] + p[..., 2, 2], 1e-9))
    x = bank["x"]
    speed = np.hypot(x[..., 7], x[..., 9])
    along = np.abs(x[..., 7] * np.cos(x[..., 3]) - x[..., 9] * np.sin(x[..., 3]))
    align = np.where(speed > 1e-6, along / np.maximum(speed, 1e-6), 1.0)
    pv = np.log(np.maximum(p[..., 7, 7] + p[..., 9, 9], 1e-9))
    return np.concatenate([phi, ptr[..., None], align[..., None], pv[..., None]], -1)


def _track_groups(table):
    """Row order by (track, frame) and each row's position within its track."""
    order = np.lexsort((table.frame, table.track_id))
    tid = table.track_id[order]
    start = np.r_[True, tid[1:] != tid[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(len(tid)), 0))
    return order, first, np.arange(len(tid)) - first


def _cum(values, first, how):
    """Running mean / max of ``values`` (rows in track order) within each track."""
    out = np.empty_like(values, dtype=np.float64)
    if how == "mean":
        c = np.cumsum(values)
        base = np.where(first > 0, c[first - 1], 0.0)
        return (c - base) / (np.arange(len(values)) - first + 1)
    for i in range(len(values)):  # max: short loop over rows (exploration only)
        out[i] = values[i] if i == first[i] else max(out[i - 1], values[i])
    return out


def history(table, phi) -> np.ndarray:
    """Causal per-track history features ``(N, 6)`` (:data:`HIST_NAMES`) in table row order."""
    order, first, pos = _track_groups(table)
    ph = phi[order]
    cols = [np.log1p(pos + 1.0), _cum(ph[:, 0], first, "mean"), _cum(ph[:, 0], first, "max"),
            _cum(ph[:, 4], first, "mean"), _cum(ph[:, 8], first, "mean"),
            _cum(ph[:, 8], first, "max")]
    h = np.stack(cols, -1)
    out = np.empty_like(h)
    out[order] = h
    return out


def align_heights(tables, how: str, gate: float = 2.0):
    """Online per-sequence vertical alignment of the two CAVs' boxes: each frame, mutually
    nearest ego / CAV-1 detections within ``gate`` m (ground plane) give ``dy = y_1 - y_0``;
    ``b`` is the running mean of every ``dy`` up to this frame; ``how`` ``"mid"`` moves both
    CAVs' boxes of the frame half way (``y_0 + b / 2``, ``y_1 - b / 2``), ``"ego"`` moves
    CAV 1's onto the ego's (``y_1 - b``)."""
    ego, cav = (dataclasses.replace(t, box3d=t.box3d.copy()) for t in tables)
    total, count = 0.0, 0
    for f in np.union1d(ego.frame, cav.frame):
        i, j = np.flatnonzero(ego.frame == f), np.flatnonzero(cav.frame == f)
        if len(i) and len(j):
            a, c = ego.box3d[i], cav.box3d[j]
            d = np.hypot(a[:, None, 3] - c[None, :, 3], a[:, None, 5] - c[None, :, 5])
            near_c, near_a = d.argmin(1), d.argmin(0)
            for k in range(len(i)):
                if near_a[near_c[k]] == k and d[k, near_c[k]] < gate:
                    total += c[near_c[k], 4] - a[k, 4]
                    count += 1
        b = total / count if count else 0.0
        if how == "mid":
            ego.box3d[i, 4] += b / 2
            cav.box3d[j, 4] -= b / 2
        else:
            cav.box3d[j, 4] -= b
    return [ego, cav]


def track_data(config: ExistenceConfig, policy: str | None = None, align: str = "none"):
    """Tracked train tables, features and labels (behind the overrides, policy, alignment)."""
    seqmap = read_seqmap(Path(config.labels) / "seqmap.txt")
    loaded = load_detection_folders([Path(d) for d in config.detections], seqmap)
    if align != "none":
        loaded = {n: align_heights(t, align) for n, t in loaded.items()}
    labels = load_label_folder(Path(config.labels), seqmap)
    batch = pad_detections([(e, loaded[e.name]) for e in seqmap])
    actor = None if policy is None else load_actor(policy)
    env = None if actor is None else actor_config(actor, config.tracker_config())
    results, _, feats = run_batch(batch if env is None else env_data(batch, env),
                                  config.tracker_config() if env is None else env,
                                  collect=collect, policy=actor)
    names = [e.name for e in seqmap]
    tables = dict(zip(names, results, strict=True))
    phis = {n: np.concatenate([f, history(tables[n], f)], -1)
            for n, f in zip(names, feats, strict=True)}
    tp = {n: tp_labels(t.frame, t.box3d, labels[n].frame, labels[n].box3d,
                       iou_threshold=config.iou_threshold) for n, t in tables.items()}
    return seqmap, labels, names, tables, phis, tp


def _track_index(tables, names):
    """Per row (names' tables concatenated) a global track index."""
    idx, at = [], 0
    for n in names:
        _, inv = np.unique(tables[n].track_id, return_inverse=True)
        idx.append(inv + at)
        at += inv.max() + 1 if len(inv) else 0
    return np.concatenate(idx), at


def fit_track_loss(phi, label, track, n_tracks, config: ExistenceConfig) -> list[float]:
    """The MLP fitted on the track-level cross-entropy: ``q_j = mean_{i in j} sigmoid(f(phi_i))``
    against ``y_j = mean_{i in j} tp_i``, each track weighted by its rows."""
    torch.manual_seed(config.seed)
    net, u, mu, sd = existence_mlp(phi, config.hidden)
    t = torch.as_tensor(track)
    n = torch.zeros(n_tracks).index_add_(0, t, torch.ones(len(t)))
    y = torch.zeros(n_tracks).index_add_(0, t, torch.as_tensor(label, dtype=torch.float32)) / n
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for _ in range(config.steps):
        p = torch.sigmoid(net(u)[:, 0])
        q = (torch.zeros(n_tracks).index_add_(0, t, p) / n).clamp(1e-6, 1 - 1e-6)
        loss = -(n * (y * q.log() + (1 - y) * (1 - q).log())).sum() / n.sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return flat_params(net, mu, sd)


def _probability(phi, params, hidden):
    """:func:`existence_probability` with any number of features (the layout is the same)."""
    import trackenv.tracker.existence_model as ex
    saved = ex.EXISTENCE_FEATURES
    ex.EXISTENCE_FEATURES = tuple(f"f{i}" for i in range(phi.shape[1]))
    try:
        return existence_probability(phi, params, hidden)
    finally:
        ex.EXISTENCE_FEATURES = saved


def _smoothed(table, p):
    """Online running mean over the track's rows of the logit of ``p``, back to a probability."""
    order, first, _ = _track_groups(table)
    lg = np.log(np.clip(p, 1e-9, 1 - 1e-9) / np.clip(1 - p, 1e-9, 1))[order]
    m = _cum(lg, first, "mean")
    out = np.empty_like(m)
    out[order] = 1.0 / (1.0 + np.exp(-m))
    return out


def _features(parts, table, phi):
    """The feature groups ``parts`` (``base``, ``hist``, ``pos``) of one sequence's rows."""
    hist = np.concatenate([phi[:, 14:15], phi[:, 17:]], -1)
    cols = {"base": [phi[:, :14]], "hist": [hist], "kin": [phi[:, 15:17]],
            "pos": [np.stack([table.box3d[:, 3] / 100.0, table.box3d[:, 5] / 40.0,
                              np.abs(table.box3d[:, 5]) / 40.0], -1)]}
    return np.concatenate([c for p in parts for c in cols[p]], -1)


def _track_fraction(table, tp):
    """``(N,)`` each row's track's true-positive fraction over the track's whole life."""
    _, inv = np.unique(table.track_id, return_inverse=True)
    return (np.bincount(inv, tp.astype(float)) / np.bincount(inv))[inv]


def scores(variant, data, config, held, fit_on):
    """``{name: (N,) score}`` of the held-out sequences under ``variant``: ``det``, ``oracle``
    or feature groups joined by ``+`` (``base+pos``), optionally ``+track`` (the track-level
    loss), ``+soft`` (each row labelled with its track's true-positive fraction) and
    ``+smooth`` (running mean of the logit)."""
    seqmap, labels, names, tables, phis, tp = data
    if variant == "det":
        return {n: tables[n].score for n in held}
    if variant == "oracle":  # ties broken at random per track: tied scores inflate AMOTA
        out, rng = {}, np.random.default_rng(0)
        for n in held:
            _, inv = np.unique(tables[n].track_id, return_inverse=True)
            frac = np.bincount(inv, tp[n].astype(float)) / np.bincount(inv)
            out[n] = (0.999 * frac + 0.001 * rng.random(len(frac)))[inv]
        return out
    words = variant.split("+")
    parts = [w for w in words if w in ("base", "hist", "pos", "kin")]
    x = np.concatenate([_features(parts, tables[n], phis[n]) for n in fit_on])
    y = np.concatenate([tp[n] for n in fit_on])
    if "soft" in words:  # each row's label: its track's true-positive fraction (the whole track)
        y = np.concatenate([_track_fraction(tables[n], tp[n]) for n in fit_on])
    if "track" in words:
        track, n_tracks = _track_index(tables, fit_on)
        params = fit_track_loss(x, y, track, n_tracks, config)
    else:
        params = fit_existence(x, y, config)
    out = {n: _probability(_features(parts, tables[n], phis[n]), params, config.hidden)
           for n in held}
    if "smooth" in words:
        out = {n: _smoothed(tables[n], p) for n, p in out.items()}
    return out


KEYS = ("AMOTA", "AMOTP", "MOTA", "Recall", "IDS")


def _frames_coasting(table, coasting):
    """``(N,)`` frames since each row's track was last updated (its run of coasting rows)."""
    order, first, _ = _track_groups(table)
    co, since = coasting[order], np.zeros(len(order), dtype=np.int64)
    for i in range(len(order)):
        since[i] = since[i - 1] + 1 if co[i] and i != first[i] else int(co[i])
    out = np.empty_like(since)
    out[order] = since
    return out


def _oracle_terminate(rule: str, table, tp) -> np.ndarray:
    """``keep (N,)`` of an oracle terminate: ``tailcut`` drops each track's rows after its last
    true positive (ended at the right frame); ``killfp1`` keeps only the first row of each track
    without a true positive (ended at its first decision, one frame after its birth)."""
    order, _, pos = _track_groups(table)
    _, inv = np.unique(table.track_id[order], return_inverse=True)
    row = np.arange(len(order))
    last_tp = np.full(inv.max(initial=-1) + 1, -1)
    np.maximum.at(last_tp, inv, np.where(tp[order], row, -1))
    if rule == "tailcut":
        keep_o = (last_tp[inv] < 0) | (row <= last_tp[inv])
    else:
        keep_o = (last_tp[inv] >= 0) | (pos == 0)
    keep = np.empty(len(order), dtype=bool)
    keep[order] = keep_o
    return keep


def post(rule: str, table, score, tp, coasting):
    """``(score, keep)`` of one sequence's rows after an output ``rule`` (the part of a variant
    after ``@``): ``gateTAU`` outputs coasting rows only if their score is >= TAU (an output
    rule ``emit &= p >= TAU`` for coasting tracks); ``sinceN`` only rows of tracks updated
    less than N frames ago; ``truegate`` only the true coasting rows
    (oracle); ``zerofp_lo`` / ``zerofp_hi`` / ``zerofp`` zero the tracks without a true positive
    whose mean score is < 0.4 / >= 0.4 / any (oracle decompositions); ``tailcut`` / ``killfp1``
    the bounds of a terminate decision (:func:`_oracle_terminate`)."""
    keep = np.ones(len(score), dtype=bool)
    if rule.startswith("gate"):
        keep = ~coasting | (score >= float(rule[4:]))
    elif rule.startswith("since"):
        keep = _frames_coasting(table, coasting) < int(rule[5:])
    elif rule == "truegate":
        keep = ~coasting | tp
    elif rule in ("tailcut", "killfp1"):
        keep = _oracle_terminate(rule, table, tp)
    elif rule.startswith("zerofp"):
        _, inv = np.unique(table.track_id, return_inverse=True)
        count = np.bincount(inv)
        false = (np.bincount(inv, tp.astype(float)) == 0)[inv]
        mean = (np.bincount(inv, score) / count)[inv]
        part = {"zerofp": mean >= 0.0, "zerofp_lo": mean < 0.4, "zerofp_hi": mean >= 0.4}
        score = np.where(false & part[rule], 0.0, score)
    else:
        raise ValueError(f"unknown output rule {rule!r}")
    return score, keep


def coasting_gate(data, config, held, fit_on, keep_share: float) -> dict:
    """``{name: (N,) keep}``: a dedicated model of the coasting rows (base features plus the
    frames since the update), fitted on ``fit_on``'s coasting rows; a held-out coasting row is
    output if its probability reaches the threshold that keeps ``keep_share`` of ``fit_on``'s
    true coasting rows (the threshold chosen on the fitting sequences only)."""
    _, _, _, tables, phis, tp = data

    def rows(n):
        co = phis[n][:, 4] > 0
        since = _frames_coasting(tables[n], co)
        return co, np.concatenate([phis[n][:, :14], np.log(since + 1.0)[:, None]], -1)

    fit = [rows(n) for n in fit_on]
    x = np.concatenate([f[co] for co, f in fit])
    y = np.concatenate([tp[n][co] for n, (co, _) in zip(fit_on, fit, strict=True)])
    params = fit_existence(x, y, config)
    tau = np.quantile(_probability(x, params, config.hidden)[y], 1.0 - keep_share)
    out = {}
    for n in held:
        co, f = rows(n)
        out[n] = ~co | (_probability(f, params, config.hidden) >= tau)
    return out


def measure(variant, data, config, folds=2) -> dict:
    """Pooled and per-fold metrics of ``variant`` (``MODEL`` or ``MODEL@RULE``, :func:`post`)."""
    seqmap, labels, names, tables, phis, tp = data
    model, _, rule = variant.partition("@")
    rescored = {}
    for k in range(folds):
        held = [n for i, n in enumerate(names) if i % folds == k]
        fit_on = [n for n in names if n not in held]
        gate = (coasting_gate(data, config, held, fit_on, float(rule[5:]))
                if rule.startswith("cgate") else {})
        for n, s in scores(model, data, config, held, fit_on).items():
            s, keep = np.asarray(s, dtype=np.float64), np.ones(len(s), dtype=bool)
            if gate:
                keep = gate[n]
            elif rule:
                s, keep = post(rule, tables[n], s, tp[n], phis[n][:, 4] > 0)
            t = tables[n]
            t = dataclasses.replace(t, **{f.name: getattr(t, f.name)[keep]
                                          for f in dataclasses.fields(t)})
            rescored[n] = dataclasses.replace(t, score=s[keep])
    row = {}
    for protocol in ("strict", "reference"):
        m = evaluate(rescored, labels, seqmap, protocol=protocol)
        row[protocol] = {k: float(m[k]) for k in KEYS}
        for k in range(folds):  # per-fold AMOTA too (learners/existence.py reports these)
            held = [n for i, n in enumerate(names) if i % folds == k]
            entries = [e for e in seqmap if e.name in held]
            mk = evaluate({n: rescored[n] for n in held}, labels, entries, protocol=protocol)
            row[protocol][f"fold{k}"] = float(mk["AMOTA"])
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/existence_v2v4real.yaml")
    parser.add_argument("--overrides", default="{}", help="JSON tracker overrides (+ config's)")
    parser.add_argument("--set", default="{}", help="JSON ExistenceConfig fields (model)")
    parser.add_argument("--variants", nargs="+", default=["det", "base", "oracle"])
    parser.add_argument("--policy", default=None, help="covariance network checkpoint")
    parser.add_argument("--align", default="none", choices=("none", "mid", "ego"),
                        help="online vertical alignment of the CAVs' boxes (align_heights)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    base = load_config(args.config, ExistenceConfig)
    config = dataclasses.replace(base, overrides={**base.overrides, **json.loads(args.overrides)},
                                 **json.loads(args.set))
    start = time.perf_counter()
    data = track_data(config, args.policy, args.align)
    print(f"# overrides {config.overrides} policy {args.policy} align {args.align}"
          f" model {json.loads(args.set)}"
          f" ({time.perf_counter() - start:.0f} s tracking)", flush=True)
    for variant in args.variants:
        r = measure(variant, data, config)
        s, f = r["strict"], r["reference"]
        print(f"| {variant} | {100 * s['AMOTA']:.2f} ({100 * s['fold0']:.2f} / "
              f"{100 * s['fold1']:.2f}) | {100 * f['AMOTA']:.2f} ({100 * f['fold0']:.2f} / "
              f"{100 * f['fold1']:.2f}) | {100 * s['AMOTP']:.2f} | {100 * s['MOTA']:.2f} / "
              f"{100 * f['MOTA']:.2f} | {100 * s['Recall']:.2f} | {s['IDS']:.0f} / "
              f"{f['IDS']:.0f} | {time.perf_counter() - start:.0f} s |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
