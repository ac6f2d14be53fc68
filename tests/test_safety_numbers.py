"""Issue 28, silently wrong numbers: a Gilbert-Elliott loss the channel cannot reach, AMOTA
inflated by tied scores, non-finite scores written, results of another class or mostly empty
(``trackenv.data.v2v_link``, ``trackenv.metrics``, ``trackenv track`` / ``eval``, the learners,
``sweep``). Each test is the probe: the command as a user runs it, its exit status, its one line."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from probes import md5_tree, one_line_error, run_cli
from scenes import two_cav_folders

import trackenv.envs  # noqa: F401 - registers the gymnasium ids
from trackenv.data import v2v_link as link
from trackenv.data.v2v_link import LinkConfig
from trackenv.envs.env_config import EnvConfig


@pytest.fixture()
def two_cavs(tmp_path):
    """Detection folders of a receiver and one CAV (two sequences of 30 and 20 frames)."""
    return two_cav_folders(tmp_path / "det", (30, 20))


# ------------------------------------------------------------------- Gilbert-Elliott reach


def _bursts(lost: np.ndarray) -> np.ndarray:
    """Lengths of the complete runs of lost messages of ``lost (n,)``."""
    edges = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    inner = (starts > 0) & (ends < lost.size)  # runs cut by the draw's ends are not whole
    return (ends - starts)[inner]


@pytest.mark.parametrize("p, burst", [(0.5, 1.0), (0.6, 2.0), (0.75, 4.0), (0.9, 9.0),
                                      (0.95, 30.0)])
def test_gilbert_elliott_reaches_the_asked_loss_and_burst_length(p, burst):
    """At and below the bound ``b / (b + 1)`` the measured loss rate and mean burst length are
    the asked ones. Bounds: the loss indicator is a two-state Markov chain with lag-1
    correlation ``rho = 1 - g - 1 / b`` (``g = p / (b (1 - p))``), so the mean of ``n`` draws has
    variance ``p (1 - p) / n * (1 + rho) / (1 - rho)``; bursts are geometric with mean ``b`` and
    variance ``b (b - 1)``. Both are asserted within 5 standard deviations (plus ``1 / n``)."""
    n = 400_000
    lost = link.message_lost(LinkConfig(packet_loss=p, loss_model="gilbert_elliott",
                                        burst_length=burst), n, np.random.default_rng(1))
    g = p / (burst * (1 - p))
    rho = 1 - g - 1 / burst
    sd_rate = math.sqrt(p * (1 - p) / n * (1 + rho) / (1 - rho))
    assert abs(lost.mean() - p) <= 5 * sd_rate + 1 / n
    runs = _bursts(lost)
    sd_burst = math.sqrt(burst * (burst - 1) / runs.size)
    assert abs(runs.mean() - burst) <= 5 * sd_burst + 1e-9


@pytest.mark.parametrize("p, burst, bound, need", [(0.6, 1.0, "0.5", "1.5"),
                                                   (0.9, 1.0, "0.5", "9"),
                                                   (0.99, 4.0, "0.8", "99")])
def test_gilbert_elliott_refuses_a_loss_beyond_its_reach(p, burst, bound, need):
    """The old channel capped its entry probability at 1 and gave loss ``b / (b + 1)`` for any
    larger ``p`` (byte-identical files for 0.5 / 0.6 / 0.9 / 0.99 at burst length 1); now such
    a ``p`` is refused with the bound and the burst length that would reach it."""
    fields = {"packet_loss": p, "loss_model": "gilbert_elliott", "burst_length": burst}
    for build in (lambda: LinkConfig(**fields), lambda: EnvConfig(**fields),
                  lambda: gym.make("trackenv/CoopTrack-v0", **fields)):
        with pytest.raises(ValueError, match="out of reach") as err:
            build()
        assert f"b / (b + 1) = {bound}" in str(err.value)
        assert f"burst_length >= p / (1 - p) = {need}" in str(err.value)
    LinkConfig(packet_loss=1.0, loss_model="gilbert_elliott", burst_length=burst)  # all lost
    LinkConfig(packet_loss=burst / (burst + 1), loss_model="gilbert_elliott",
               burst_length=burst)  # the bound itself


def test_track_refuses_an_unreachable_gilbert_elliott_loss(two_cavs, tmp_path, capsys):
    out = tmp_path / "out"
    before = md5_tree(tmp_path / "det")
    one_line_error(capsys, ["track", "--detections", *two_cavs, "--out", out, "--packet-loss",
                            "0.9", "--loss-model", "gilbert_elliott", "--burst-length", "1"],
                   "packet_loss 0.9", "b / (b + 1) = 0.5", "loss_model 'bernoulli'")
    assert not out.exists() and md5_tree(tmp_path / "det") == before
    code, _, _ = run_cli(capsys, ["track", "--detections", *two_cavs, "--out", out,
                                  "--packet-loss", "0.9", "--loss-model", "gilbert_elliott",
                                  "--burst-length", "9"])
    assert code == 0 and len(list(out.glob("*.txt"))) == 2


# ------------------------------------------------------------------- results that mislead

LABEL = "{f} {i} {kind} 0 0 0 0 0 0 0 1.5 2.0 4.0 {x} -0.9 10.0 0.02"


def _eval_folders(root, sequences: int = 3, *, kind: str = "Car", empty=(), scores=None):
    """Labels of 2 cars over 6 frames per sequence and results following them (type ``kind``,
    per-object scores ``scores`` or 0.9 / 0.4); the sequences in ``empty`` get empty files."""
    labels, tracks = root / "labels", root / "tracks"
    labels.mkdir(parents=True)
    tracks.mkdir()
    names = [f"{k:04d}" for k in range(sequences)]
    (labels / "seqmap.txt").write_text("".join(f"{n} empty 000000 000005\n" for n in names))
    for n in names:
        lab, res = [], []
        for f in range(6):
            for i, x, score in ((1, 0.0, 0.9), (2, 20.0, 0.4)):
                lab.append(LABEL.format(f=f, i=i, kind="Car", x=x))
                score = score if scores is None else scores[i - 1]
                res.append(f"{LABEL.format(f=f, i=i, kind=kind, x=x + 0.1)} {score}")
        (labels / f"{n}.txt").write_text("\n".join(lab) + "\n")
        (tracks / f"{n}.txt").write_text("" if n in empty else "\n".join(res) + "\n")
    return tracks, labels


def _eval_json(capsys, tracks, labels, out, *extra) -> tuple[dict, list[str]]:
    """``trackenv eval --json`` (exit 0): the JSON and the warning lines on stderr."""
    import json

    code, _, err = run_cli(capsys, ["eval", "--tracks", tracks, "--labels", labels, "--json",
                                    out, *extra])
    assert code == 0 and "Traceback" not in err, err
    warned = [line.removeprefix("trackenv eval: warning: ") for line in err.splitlines()
              if line.startswith("trackenv eval: warning: ")]
    return json.loads(out.read_text()), warned


def _one_box_tracks(folder, scores):
    """``len(scores)`` objects, one per frame (each its own one-box track), and results that
    match them with the given track scores."""
    labels, tracks = folder / "labels", folder / "tracks"
    labels.mkdir(parents=True)
    tracks.mkdir()
    (labels / "seqmap.txt").write_text(f"0000 empty 000000 {len(scores) - 1:06d}\n")
    lab = [LABEL.format(f=f, i=f, kind="Car", x=0.0) for f in range(len(scores))]
    res = [f"{LABEL.format(f=f, i=f, kind='Car', x=0.1)} {s}" for f, s in enumerate(scores)]
    (labels / "0000.txt").write_text("\n".join(lab) + "\n")
    (tracks / "0000.txt").write_text("\n".join(res) + "\n")
    return tracks, labels


def test_tied_scores_are_flagged_in_the_json_itself(tmp_path, capsys):
    """20 of 50 one-box tracks tied at 0.9 span several recall levels of one threshold: the
    JSON counts them (``tied_score_levels``) and carries the warning that stderr shows; distinct
    scores carry neither. The input files are left as they were."""
    distinct = [round(0.99 - 0.01 * k, 2) for k in range(50)]
    tracks, labels = _one_box_tracks(tmp_path / "distinct", distinct)
    result, warned = _eval_json(capsys, tracks, labels, tmp_path / "d.json")
    assert result["tied_score_levels"] == 0 and result["warnings"] == warned == []
    tracks, labels = _one_box_tracks(tmp_path / "tied", [0.9] * 20 + distinct[20:])
    before = md5_tree(tmp_path / "tied")
    result, warned = _eval_json(capsys, tracks, labels, tmp_path / "t.json")
    thresholds = [row["threshold"] for row in result["per_threshold"]]
    shared = sum(a == b for a, b in zip(thresholds[:-1], thresholds[1:], strict=True))
    assert result["tied_score_levels"] == shared
    assert result["tied_score_levels"] > 0 and result["warnings"] == warned
    assert len(warned) == 1 and "share their score threshold" in warned[0]
    assert md5_tree(tmp_path / "tied") == before


def test_unranked_scores_are_flagged_in_the_json_and_on_tracks_table(tmp_path, capsys):
    """Detections that all score 0.6 give tracks that rank nothing: ``eval --json`` carries the
    warning, and ``trackenv track --data`` (which evaluates and prints its own table) warns on
    stderr instead of printing the inflated AMOTA silently."""
    tracks, labels = _eval_folders(tmp_path / "e", scores=(0.5, 0.5))
    result, warned = _eval_json(capsys, tracks, labels, tmp_path / "m.json")
    assert result["warnings"] == warned and "every track score is 0.5" in warned[0]
    data = tmp_path / "data"
    assert run_cli(capsys, ["synth", "--out", data, "--sequences", "1", "--frames", "12",
                            "--splits", "test"])[0] == 0
    for path in (data / "detections" / "test").rglob("*.txt"):
        rows = [line.split(",") for line in path.read_text().splitlines()]
        path.write_text("".join(",".join(r[:6] + ["0.600000"] + r[7:]) + "\n" for r in rows))
    before = md5_tree(data)
    code, out, err = run_cli(capsys, ["track", "--data", data, "--out", tmp_path / "o"])
    assert code == 0 and "reference" in out and "Traceback" not in err
    assert "trackenv track: warning: AMOTA needs a ranking of track scores" in err
    assert "every track score is 0.6" in err and md5_tree(data) == before


def test_results_of_another_class_are_flagged(tmp_path, capsys):
    """Pedestrian tracks evaluated as car read AMOTA 0 with no word before; now the result counts
    the boxes of another class and says so."""
    tracks, labels = _eval_folders(tmp_path, kind="Pedestrian")
    result, warned = _eval_json(capsys, tracks, labels, tmp_path / "m.json")
    assert result["AMOTA"] == 0.0 and result["other_class_boxes"] == 3 * 12
    assert result["warnings"] == warned
    assert any("only 0 of the 36 output boxes" in w and "Pedestrian 36" in w for w in warned)
    own, warned = _eval_json(capsys, tracks, labels, tmp_path / "p.json", "--category",
                             "pedestrian")
    assert own["other_class_boxes"] == 0 and not any("output boxes" in w for w in warned)


def test_mostly_empty_results_are_flagged(tmp_path, capsys):
    tracks, labels = _eval_folders(tmp_path, 3, empty=("0001", "0002"))
    result, warned = _eval_json(capsys, tracks, labels, tmp_path / "m.json")
    assert result["sequences_without_output"] == 2 and result["warnings"] == warned
    assert any("2 of the 3 sequences have car ground truth but no car output box" in w
               for w in warned)
    whole, warned = _eval_json(capsys, *_eval_folders(tmp_path / "whole", 3), tmp_path / "w.json")
    assert whole["sequences_without_output"] == 0 and not any("sequences have" in w
                                                               for w in warned)


def test_the_height_rules_ignored_boxes_are_counted_and_said(tmp_path, capsys):
    """Under ``reference`` a never-matched box at most 25 px high costs nothing (these files have
    no 2D boxes, so every box is that small): a duplicate of every box with a new id leaves the
    metrics unchanged, and the result now counts the ignored boxes (here all the duplicates:
    nothing else is exempt, so they are ``iTR``) and the command says so; ``strict`` ignores
    none."""
    tracks, labels = _eval_folders(tmp_path)
    for path in tracks.glob("0*.txt"):
        lines = path.read_text().splitlines()
        dup = [" ".join([f[0], str(int(f[1]) + 100), *f[2:]]) for f in map(str.split, lines)]
        path.write_text("\n".join(lines + dup) + "\n")
    code, out, _ = run_cli(capsys, ["eval", "--tracks", tracks, "--labels", labels, "--json",
                                    tmp_path / "r.json"])
    import json

    ref = json.loads((tmp_path / "r.json").read_text())
    assert code == 0 and ref["height_ignored_boxes"] == ref["iTR"] == 36 and ref["FP"] == 0
    assert "reference: 36 of the 72 output boxes at the best threshold ignored by the 2D-height" \
        " rule" in out
    code, out, _ = run_cli(capsys, ["eval", "--tracks", tracks, "--labels", labels, "--protocol",
                                    "strict", "--json", tmp_path / "s.json"])
    strict = json.loads((tmp_path / "s.json").read_text())
    assert strict["height_ignored_boxes"] == 0 and strict["FP"] == 36 and "2D-height" not in out


def test_the_learners_log_the_held_out_warnings(tmp_path):
    """A policy-gradient run's held-out evaluation (iteration 0 only) on detections that all
    score 0.6: the warning is in the run's log lines and counted in its log record."""
    import dataclasses
    import json

    from learners.pg_common import PGConfig, run
    from learners.sets import EvalSet
    from trackenv.data import synthetic
    from trackenv.envs import functional as core

    scen = synthetic.generate(synthetic.SynthConfig.default(sequences=1, frames=20), seed=0,
                              split="train")
    flat = [dataclasses.replace(s, detections=tuple(
        dataclasses.replace(d, score=np.full(len(d), 0.6)) for d in s.detections))
        for s in scen.sequences]
    scen = dataclasses.replace(scen, sequences=tuple(flat))
    data = core.from_scenario(scen)
    val = EvalSet(data, dict(scen.labels), tuple(scen.seqmap))
    lines: list[str] = []
    run(PGConfig(iterations=0, out_dir=str(tmp_path / "run"), progress=False), update=None,
        data=(data, val), log=lines.append)
    assert any(line.startswith("warning (held-out, iteration 0): AMOTA needs a ranking")
               for line in lines), lines
    record = json.loads((tmp_path / "run" / "log.json").read_text())[0]
    assert record["iteration"] == 0 and record["val_warnings"] >= 1


def test_sweep_summaries_keep_the_warnings_and_average_only_numbers():
    from learners.sweep_seed import _scalars
    from trackenv.commands.sweep import aggregate

    seeds = {s: {"status": "ok", "test": {"reference": _scalars(
        {"AMOTA": a, "TP": 3, "tied_score_levels": t, "warnings": w})}}
        for s, (a, t, w) in {1: (0.5, 2, ["tied"]), 2: (0.7, 0, [])}.items()}
    assert seeds[1]["test"]["reference"]["warnings"] == ["tied"]
    mean, std = aggregate(seeds)
    assert mean["reference"] == {"AMOTA": 0.6, "TP": 3.0, "tied_score_levels": 1.0}
    assert "warnings" not in std["reference"]


# ------------------------------------------------------------------- non-finite output


def test_a_huge_track_score_scale_is_refused_at_load(two_cavs, tmp_path, capsys):
    """A life-cycle checkpoint with ``track_score_scale`` 1e300 wrote -inf scores (exit 0) that
    ``trackenv eval`` refuses; now the value is bounded when the file is read."""
    import torch

    from trackenv.policy.lifecycle_network import (
        MAX_TRACK_SCORE_SCALE,
        LifecycleNet,
        save_lifecycle_policy,
    )

    for value in (1e300, MAX_TRACK_SCORE_SCALE * 2, float("inf"), "4", [4.0]):
        path = tmp_path / "huge.pt"
        payload = save_lifecycle_policy(None, LifecycleNet(), extra={"track_score_scale": value})
        torch.save(payload, path)
        one_line_error(capsys, ["track", "--detections", *two_cavs, "--out", tmp_path / "o",
                                "--policy", path], path, "track_score_scale", repr(value))
        assert not (tmp_path / "o").exists()


def test_track_never_writes_a_non_finite_number(two_cavs, tmp_path, capsys, monkeypatch):
    """Whatever drives the tracker out of float range, no result file with ``inf`` / ``nan`` is
    written (eval would refuse it): one line naming the sequence, frame and track, exit 2, and
    a previous run in ``--out`` left as it was."""
    import dataclasses

    from trackenv.commands import track

    out = tmp_path / "out"
    assert run_cli(capsys, ["track", "--detections", *two_cavs, "--out", out])[0] == 0
    before = md5_tree(out)
    real = track.run_tracking

    def overflowing(*args, **kwargs):
        result = real(*args, **kwargs)
        table = result.tables["0001"]
        score = table.score.copy()
        score[4] = -np.inf
        return dataclasses.replace(result, tables={**result.tables, "0001": dataclasses.replace(
            table, score=score)})

    monkeypatch.setattr(track, "run_tracking", overflowing)
    table = real(two_cavs, track.tracker_config(None, 2),
                 track.load_seqmap(None, two_cavs)[0], progress=False).tables["0001"]
    one_line_error(capsys, ["track", "--detections", *two_cavs, "--out", out],
                   f"sequence 0001, frame {int(table.frame[4])}, track {int(table.track_id[4])}",
                   "non-finite score (-inf)", "no result file written")
    assert md5_tree(out) == before
