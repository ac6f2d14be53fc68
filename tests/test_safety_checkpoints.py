"""Issue 16, checkpoints: inert loading, one-line refusals, honest ``--resume``, exact resume,
and no learner run overwriting a shipped ``checkpoints/*.pt`` without ``--ship``."""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path

import pytest
import torch

from learners import common
from learners.pg_common import PGConfig, PGDataConfig, load_sets, run
from learners.ppo import PPOUpdate
from trackenv.envs.features import PositionalConfig
from trackenv.policy.covariance_network import CovarianceNetConfig

REPO = Path(__file__).resolve().parents[1]


class _Payload:
    """Unpickling this calls ``os.system``: a hostile ``last.pt``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _hostile(path: Path, marker: Path) -> Path:
    torch.save({"format": common.CHECKPOINT_FORMAT, "x": _Payload(marker)}, path)
    return path


def _net_and_opt(width: int = 2):
    net = torch.nn.Linear(3, width)
    return net, torch.optim.Adam(net.parameters(), lr=0.1)


def test_a_pickled_payload_is_not_run(tmp_path):
    marker = tmp_path / "ran"
    path = _hostile(tmp_path / "last.pt", marker)
    net, _ = _net_and_opt()
    with pytest.raises(ValueError, match=r"^not a trackenv checkpoint: .*last\.pt"):
        common.load_checkpoint(path, modules={"net": net})
    assert not marker.exists()


@pytest.mark.parametrize("content", [b"", b"\x00garbage" * 50, "truncated"])
def test_broken_files_are_one_line_refusals(tmp_path, content):
    path = tmp_path / "last.pt"
    net, opt = _net_and_opt()
    if content == "truncated":
        common.save_checkpoint(path, epoch=1, modules={"net": net}, optimizers={"adam": opt})
        path.write_bytes(path.read_bytes()[:200])
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError) as err:
        common.read_checkpoint(path)
    assert str(err.value).startswith(f"not a trackenv checkpoint: {path}")
    assert "\n" not in str(err.value)


def test_another_architecture_is_refused_in_one_line(tmp_path):
    net, opt = _net_and_opt(2)
    common.save_checkpoint(tmp_path / "c.pt", epoch=1, modules={"net": net},
                           optimizers={"adam": opt})
    wide, wide_opt = _net_and_opt(5)
    with pytest.raises(ValueError) as err:
        common.load_checkpoint(tmp_path / "c.pt", modules={"net": wide},
                               optimizers={"adam": wide_opt})
    assert str(err.value).startswith("not a trackenv checkpoint:") and "\n" not in str(err.value)


def test_the_whole_state_loads_with_weights_only(tmp_path):
    net, opt = _net_and_opt()
    net(torch.ones(1, 3)).sum().backward()
    opt.step()
    common.save_checkpoint(tmp_path / "c.pt", epoch=2, modules={"net": net},
                           optimizers={"adam": opt}, history=[{"epoch": 1, "x": float("-inf")}],
                           extra={"best": (1.0, 2.0)})
    payload = torch.load(tmp_path / "c.pt", weights_only=True)  # raises on any pickled object
    assert payload["epoch"] == 2 and payload["extra"]["best"] == (1.0, 2.0)


def test_resume_refuses_another_learner_and_reports_changed_settings(tmp_path):
    net, opt = _net_and_opt()
    common.save_checkpoint(tmp_path / "last.pt", epoch=1, modules={"net": net},
                    optimizers={"adam": opt}, identity={"learner": "ppo"},
                    settings={"lr": 0.1, "seed": 0})
    with pytest.raises(ValueError, match="another learner .*'ppo'.* 'supervised'"):
        common.resume_checkpoint(tmp_path, resume=True, modules={"net": net},
                                 identity={"learner": "supervised"})
    lines: list[str] = []
    other, other_opt = _net_and_opt()
    for group in other_opt.param_groups:
        group["lr"] = 0.01
    common.resume_checkpoint(tmp_path, resume=True, modules={"net": other},
                             optimizers={"adam": other_opt}, identity={"learner": "ppo"},
                             settings={"lr": 0.01, "seed": 3}, warn=lines.append)
    assert any("lr changed from 0.1 to 0.01" in line for line in lines)
    assert any("seed changed from 0 to 3" in line for line in lines)
    assert other_opt.param_groups[0]["lr"] == 0.01  # the new value applies


def test_resume_without_a_checkpoint_says_so(tmp_path):
    lines: list[str] = []
    net, _ = _net_and_opt()
    got = common.resume_checkpoint(tmp_path, resume=True, modules={"net": net},
                                   warn=lines.append)
    assert got is None and lines and "no checkpoint" in lines[0] and "fresh" in lines[0]


# ------------------------------------------------------------------- learner runs


def _tiny(tmp_path, **changes) -> PGConfig:
    base = PGConfig(
        data=PGDataConfig(source="synthetic", synth_sequences=1, synth_val_sequences=1,
                          synth_frames=20),
        net=CovarianceNetConfig(use_bev=False, hidden=(8,),
                                positional=PositionalConfig(num_frequencies=2)),
        num_envs=4, frames_per_env=10, window=10, iterations=4, lr=3e-2, epochs=1,
        minibatch=40, eval_every=2, out_dir=str(tmp_path / "run"), progress=False,
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def sets():
    return load_sets(_tiny(Path(".")).data)[:2]


def test_a_resumed_ppo_run_draws_the_same_numbers(tmp_path, sets):
    quiet = {"data": sets, "log": lambda *_: None}
    full = run(_tiny(tmp_path, out_dir=str(tmp_path / "full")), PPOUpdate(), **quiet)
    cut = _tiny(tmp_path, out_dir=str(tmp_path / "cut"))
    run(cut, PPOUpdate(), iterations=2, **quiet)
    resumed = run(cut, PPOUpdate(), resume=True, **quiet)
    keys = ("mean_reward", "val_amota", "env_steps")
    assert ([[r.get(k) for k in keys] for r in resumed["history"]]
            == [[r.get(k) for k in keys] for r in full["history"]])
    a = common.read_checkpoint(tmp_path / "full" / "last.pt")["modules"]
    b = common.read_checkpoint(tmp_path / "cut" / "last.pt")["modules"]
    for name in a:
        for k in a[name]:
            assert torch.equal(a[name][k], b[name][k]), (name, k)


def test_a_window_longer_than_a_batch_is_refused():
    with pytest.raises(ValueError, match="dividing frames_per_env"):
        PGConfig(frames_per_env=5, window=10)  # each iteration starts fresh episodes


def test_ppo_resume_refuses_a_reinforce_checkpoint(tmp_path, sets):
    config = _tiny(tmp_path, iterations=1, algorithm="reinforce")
    run(config, PPOUpdate(), data=sets, log=lambda *_: None)
    with pytest.raises(ValueError, match="another learner"):
        run(dataclasses.replace(config, algorithm="ppo"), PPOUpdate(), resume=True, data=sets,
            log=lambda *_: None)


def test_a_run_leaves_the_shipped_checkpoint_alone_without_ship(tmp_path, sets):
    target = tmp_path / "shipped.pt"
    target.write_bytes(b"shipped")
    lines: list[str] = []
    config = _tiny(tmp_path, iterations=1, checkpoint=str(target))
    run(config, PPOUpdate(), data=sets, log=lines.append)
    assert target.read_bytes() == b"shipped"
    assert any("--ship" in line for line in lines)
    run(config, PPOUpdate(), data=sets, log=lines.append, ship=True)
    assert "state_dict" in torch.load(target, weights_only=True)


def test_learner_cli_refuses_a_hostile_last_pt_in_one_line(tmp_path, capsys):
    from learners import pg_common

    marker = tmp_path / "ran"
    out = tmp_path / "run"
    out.mkdir()
    _hostile(out / "last.pt", marker)
    code = pg_common.main(["--config", str(REPO / "configs" / "ppo_synthetic.yaml"),
                           "--out-dir", str(out), "--resume", "--iterations", "0",
                           "--no-progress", "--set", "data={source: synthetic,"
                           " synth_sequences: 1, synth_val_sequences: 1, synth_frames: 12}"],
                          PPOUpdate(), "ppo")
    err = capsys.readouterr().err.strip()
    assert code == 2 and not marker.exists()
    assert len(err.splitlines()) == 1 and "not a trackenv checkpoint" in err


def test_existence_learner_refuses_the_shipped_file_without_ship(capsys):
    from learners import existence

    shipped = REPO / "checkpoints" / "v2v4real_existence.json"
    before = shipped.read_bytes()
    code = existence.main(["--config", str(REPO / "configs" / "existence_v2v4real.yaml"),
                           "--out", str(shipped)])
    assert code == 2 and "--ship" in capsys.readouterr().err
    assert shipped.read_bytes() == before


def test_existence_learner_writes_only_into_its_run_and_ships_only_when_told(
        tmp_path, monkeypatch, capsys):
    """Run from another folder (issue 33: it once overwrote that folder's ``checkpoints/``
    copy): the fit goes into the run folder; the config's ``checkpoint`` only with --ship."""
    from learners import existence
    from trackenv.data import synthetic

    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=20), seed=1,
                                  split="train")
    root = synthetic.write_scenario(scenario, tmp_path / "data")
    dets = "".join(f"  - {root / 'detections' / 'train' / c}\n" for c in scenario.cav_names)
    work = tmp_path / "elsewhere"
    (work / "checkpoints").mkdir(parents=True)
    shipped = work / "checkpoints" / "e.json"
    shipped.write_text("shipped")
    (work / "e.yaml").write_text(
        f"detections:\n{dets}labels: {root / 'labels' / 'train'}\nhidden: [4]\nsteps: 5\n"
        "batch_size: 256\nfolds: 1\nout_dir: runs/e\ncheckpoint: checkpoints/e.json\n")
    monkeypatch.chdir(work)
    before = {p for p in work.rglob("*")}
    assert existence.main(["--config", "e.yaml", "--no-progress"]) == 0
    assert "pass --ship" in capsys.readouterr().out and shipped.read_text() == "shipped"
    written = {p for p in work.rglob("*")} - before
    assert {p.relative_to(work).parts[:2] for p in written} == {("runs",), ("runs", "e")}
    assert (work / "runs" / "e" / "e.json").is_file()  # named as the shipped checkpoint
    assert existence.main(["--config", "e.yaml", "--no-progress", "--ship"]) == 0
    assert shipped.read_text() == (work / "runs" / "e" / "e.json").read_text()


def test_atomic_save_round_trips_through_bytes():
    buf = io.BytesIO()
    torch.save(common.rng_state(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    common.set_rng_state(state)
    assert torch.equal(torch.rand(3), (common.set_rng_state(state), torch.rand(3))[1])
