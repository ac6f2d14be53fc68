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
from scenes import moving_cars

import trackenv.envs  # noqa: F401 - registers the gymnasium ids
from trackenv.data import v2v_link as link
from trackenv.data.v2v4real import SeqMapEntry, write_detections, write_seqmap
from trackenv.data.v2v_link import LinkConfig
from trackenv.envs.env_config import EnvConfig


@pytest.fixture()
def two_cavs(tmp_path):
    """Detection folders of a receiver and one CAV (two sequences of 30 and 20 frames)."""
    rng = np.random.default_rng(0)
    entries = [SeqMapEntry("0000", 0, 29), SeqMapEntry("0001", 0, 19)]
    folders = []
    for cav in ("ego", "1"):
        folder = tmp_path / "det" / cav
        for e in entries:
            write_detections(folder / f"{e.name}.txt", moving_cars(rng, e.num_frames))
        write_seqmap(folder / "seqmap.txt", entries)
        folders.append(folder)
    return folders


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
