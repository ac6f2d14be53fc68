"""``trackenv track --send``: "send all" writes a plain run's files byte for byte (with and
without a V2V link, with ego-motion compensation), "send none" the receiver alone's; the bytes
line; a learned policy file; one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from trackenv import cli
from trackenv.data import synthetic


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    """A written synthetic split with 3 CAVs (``trackenv synth`` layout)."""
    root = tmp_path_factory.mktemp("send") / "data"
    scen = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=30, cavs=3),
                              seed=2, split="test")
    return synthetic.write_scenario(scen, root)


def _folders(root: Path, cavs=("ego", "1", "2")) -> list[str]:
    return [str(root / "detections" / "test" / c) for c in cavs]


def _track(root: Path, out: Path, *extra, cavs=("ego", "1", "2")) -> int:
    return cli.main(["track", "--detections", *_folders(root, cavs), "--seqmap",
                     str(root / "labels" / "test" / "seqmap.txt"), "--out", str(out), *extra])


def _same_files(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir()) and names
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.parametrize("extra", [(), ("--latency-ms", "150", "--packet-loss", "0.3",
                                        "--jitter-ms", "30", "--seed", "4"),
                                   ("--poses", "{root}/poses/test", "--axes", "v2v4real",
                                    "--latency-ms", "200")],
                         ids=["perfect", "link", "poses-link"])
def test_send_all_writes_the_plain_files(scenario, tmp_path, capsys, extra):
    extra = [e.format(root=scenario) for e in extra]
    assert _track(scenario, tmp_path / "plain", *extra) == 0
    assert _track(scenario, tmp_path / "all", "--send", "all", *extra) == 0
    printed = capsys.readouterr().out
    assert "bytes/frame sent" in printed and "0 dropped by the budget" in printed
    _same_files(tmp_path / "plain", tmp_path / "all")


def test_send_none_writes_the_receiver_alone(scenario, tmp_path):
    assert _track(scenario, tmp_path / "alone", "--preset", "dmstrack", cavs=("ego",)) == 0
    assert _track(scenario, tmp_path / "none", "--send", "none") == 0
    _same_files(tmp_path / "alone", tmp_path / "none")


def test_budget_and_rules_print_their_bytes(scenario, tmp_path, capsys):
    assert _track(scenario, tmp_path / "k", "--send", "topk:3", "--batch") == 0
    printed = capsys.readouterr().out
    # 2 CAVs x at most 3 boxes x 28 bytes per frame
    line = next(x for x in printed.splitlines() if x.startswith("sending:"))
    assert float(line.split(":")[2].split()[0]) <= 2 * 3 * 28
    assert _track(scenario, tmp_path / "b", "--send", "unseen:2", "--byte-budget", "56") == 0
    printed = capsys.readouterr().out
    assert "budget 56 B per CAV and frame" in printed and " 0 dropped" not in printed


def test_learned_policy_file(scenario, tmp_path, capsys):
    from trackenv.policy.send_network import SendNet, SendNetConfig, save_send_policy

    path = tmp_path / "never.pt"
    save_send_policy(path, SendNet(SendNetConfig(init_logit=-5.0)))  # sends (almost) nothing
    assert _track(scenario, tmp_path / "learned", "--send", str(path)) == 0
    assert _track(scenario, tmp_path / "none", "--send", "none") == 0
    _same_files(tmp_path / "learned", tmp_path / "none")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    assert _track(scenario, tmp_path / "x", "--send", str(tmp_path / "bad.pt")) == 2
    assert "not a trackenv sending-policy checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (("--send", "top:2"), "sending policy must be one of"),
    (("--send", "all", "--byte-budget", "-1"), "--byte-budget must be >= 0"),
    (("--send", "all", "--category", "car"), "--send excludes --category"),
])
def test_errors_are_one_line(scenario, tmp_path, capsys, extra, message):
    assert _track(scenario, tmp_path / "e", *extra) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_one_folder_is_refused(scenario, tmp_path, capsys):
    assert _track(scenario, tmp_path / "e", "--send", "all", cavs=("ego",)) == 2
    assert "at least two --detections" in capsys.readouterr().err
