"""``trackenv track --policy`` / ``--policy-module`` with outside actors (trackenv.policy.actors):
the result files are those of the same actor through ``core.rollout_tracks`` and its metrics those
of ``evaluate_policy``; foreign or pickled files and bad specs are one-line errors (exit 2)."""

from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

import actor_factories
import pytest
import torch
from tensordict.nn import InteractionType, set_interaction_type

from trackenv import cli
from trackenv.data import synthetic
from trackenv.data.v2v4real import write_tracking
from trackenv.envs import functional as core
from trackenv.envs.features import PositionalConfig
from trackenv.envs.torchrl_env import evaluate_policy
from trackenv.metrics import evaluate_folders
from trackenv.policy.actors import CHECKPOINT_LOADERS, load_actor
from trackenv.policy.covariance_network import (
    CovarianceNet,
    CovarianceNetConfig,
    covariance_module,
    save_policy,
)

SPLIT = "test"


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """A small synthetic scenario in the V2V4Real layout ``ROOT/detections/det/test/<cav>``,
    ``ROOT/labels/test`` (what ``load_v2v4real`` and ``trackenv track`` both read)."""
    scenario = synthetic.generate(synthetic.SynthConfig.default(sequences=2, frames=25), seed=3,
                                  split=SPLIT)
    out = synthetic.write_scenario(scenario, tmp_path_factory.mktemp("synth"))
    (out / "detections" / "det").mkdir()
    (out / "detections" / SPLIT).rename(out / "detections" / "det" / SPLIT)
    return out


def _cavs(root: Path) -> list[str]:
    return sorted(p.name for p in (root / "detections" / "det" / SPLIT).iterdir() if p.is_dir())


def _track(root: Path, out: Path, *policy) -> int:
    folders = [str(root / "detections" / "det" / SPLIT / c) for c in _cavs(root)]
    return cli.main(["track", "--preset", "dmstrack", "--detections", *folders,
                     "--seqmap", str(root / "labels" / SPLIT / "seqmap.txt"), "--out", str(out),
                     *map(str, policy)])


def _rollout_files(root: Path, actor, out: Path) -> None:
    """The result files of ``actor`` through ``core.rollout_tracks`` on the same files."""
    data = core.load_v2v4real(root, split=SPLIT, cavs=_cavs(root), detector="det")
    config = core.EnvConfig()
    with set_interaction_type(InteractionType.DETERMINISTIC):
        tables = core.rollout_tracks(core.env_data(data, config), config=config, policy=actor)
    for name, table in tables.items():
        write_tracking(out / f"{name}.txt", table)


def _same_files(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.glob("*.txt"))
    assert names and names == sorted(p.name for p in b.glob("*.txt"))
    for name in names:
        assert (a / name).read_text() == (b / name).read_text(), name


@pytest.mark.parametrize("module", [actor_factories.DictActor, actor_factories.NamedActor])
def test_torchscript_actor_matches_rollout_tracks(root, tmp_path, module):
    script = tmp_path / "actor.pt"
    actor_factories.save_script(module(), script)
    assert _track(root, tmp_path / "cli", "--policy", script, "--trust-code") == 0
    _rollout_files(root, load_actor(script, trust_code=True), tmp_path / "rollout")
    _same_files(tmp_path / "cli", tmp_path / "rollout")
    assert _track(root, tmp_path / "constant") == 0  # the actions do change the tracks
    assert any((tmp_path / "cli" / p.name).read_text() != p.read_text()
               for p in (tmp_path / "constant").glob("*.txt"))
    metrics = evaluate_policy(load_actor(script, trust_code=True), split=SPLIT, data_root=root,
                              cavs=_cavs(root), detector="det")
    from_files = evaluate_folders(tmp_path / "cli", root / "labels" / SPLIT)
    assert metrics["AMOTA"] == pytest.approx(from_files["AMOTA"], abs=1e-12)
    assert (metrics["TP"], metrics["FP"]) == (from_files["TP"], from_files["FP"])


def test_covariance_checkpoint_matches_rollout_tracks_with_its_action_scale(root, tmp_path):
    torch.manual_seed(2)
    net = CovarianceNet(CovarianceNetConfig(use_bev=False, hidden=(8,),
                                            positional=PositionalConfig(num_frequencies=2)))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5 * torch.randn_like(p))  # a fresh network acts 0 (the constant covariance)
    path = tmp_path / "policy.pt"
    save_policy(path, net)
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "action_scale": 0.7}, path)
    assert _track(root, tmp_path / "cli", "--policy", path) == 0
    data = core.load_v2v4real(root, split=SPLIT, cavs=_cavs(root), detector="det")
    config = core.EnvConfig(action_scale=0.7)
    tables = core.rollout_tracks(core.env_data(data, config), config=config,
                                 policy=covariance_module(net.eval()))
    for name, table in tables.items():
        write_tracking(tmp_path / "rollout" / f"{name}.txt", table)
    _same_files(tmp_path / "cli", tmp_path / "rollout")


def test_policy_module_with_weights_matches_rollout_tracks(root, tmp_path):
    torch.manual_seed(5)
    actor = actor_factories.tanh_normal_actor()
    weights = tmp_path / "weights.pt"
    torch.save(actor.state_dict(), weights)
    spec = "actor_factories:tanh_normal_actor"
    assert _track(root, tmp_path / "cli", "--policy-module", spec, "--policy-weights",
                  weights) == 0
    _rollout_files(root, actor, tmp_path / "rollout")
    _same_files(tmp_path / "cli", tmp_path / "rollout")
    assert _track(root, tmp_path / "other", "--policy-module", spec) == 0  # fresh weights
    assert any((tmp_path / "cli" / p.name).read_text() != p.read_text()
               for p in (tmp_path / "other").glob("*.txt"))


def _one_line(capsys, code: int, *needles) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("trackenv track: error: "), err
    for needle in needles:
        assert str(needle) in err, (needle, err)
    return err


def test_foreign_and_pickled_files_are_refused(root, tmp_path, capsys):
    pickled = tmp_path / "pickled.pt"
    torch.save({"net": subprocess.Popen}, pickled)  # a pickled global: refused, not imported
    foreign = tmp_path / "foreign.pt"
    torch.save({"format": "someone.else/1", "w": torch.zeros(2)}, foreign)
    a_zip = tmp_path / "a.zip"
    with zipfile.ZipFile(a_zip, "w") as z:
        z.writestr("x/code/y.py", "print(1)")
        z.writestr("x/constants.pkl", b"junk")
    text = tmp_path / "text.pt"
    text.write_text("not a policy\n")
    for path, why in ((pickled, "weights_only"), (foreign, "someone.else/1"),
                      (a_zip, "TorchScript"), (text, "not a trackenv policy")):
        _one_line(capsys, _track(root, tmp_path / "o", "--policy", path), path, why)
    _one_line(capsys, _track(root, tmp_path / "o", "--policy", tmp_path / "none.pt"), "none.pt")
    assert not (tmp_path / "o").exists()
    from trackenv.policy import covariance_network as policy
    from trackenv.policy import lifecycle_network as lifecycle_policy

    assert set(CHECKPOINT_LOADERS) == {policy.CHECKPOINT_FORMAT, lifecycle_policy.CHECKPOINT_FORMAT}


@pytest.mark.parametrize("argv, needle", [
    (["--policy-module", "no_such_module_x:make"], "cannot import no_such_module_x"),
    (["--policy-module", "actor_factories:missing"], "no 'missing'"),
    (["--policy-module", "actor_factories:not_an_actor"], "not a callable"),
    (["--policy-module", "not a spec"], "pkg.module:factory"),
    (["--policy-weights", "w.pt"], "--policy-weights needs --policy-module"),
])
def test_bad_policy_modules_are_one_line(root, tmp_path, capsys, argv, needle):
    _one_line(capsys, _track(root, tmp_path / "o", *argv), needle)


def test_weights_that_do_not_fit_or_are_pickled(root, tmp_path, capsys):
    spec = "actor_factories:tanh_normal_actor"
    bad = tmp_path / "bad.pt"
    torch.save({"nope": torch.zeros(3)}, bad)
    _one_line(capsys, _track(root, tmp_path / "o", "--policy-module", spec, "--policy-weights",
                             bad), bad, "does not fit")
    pickled = tmp_path / "pickled.pt"
    torch.save({"w": subprocess.Popen}, pickled)
    _one_line(capsys, _track(root, tmp_path / "o", "--policy-module", spec, "--policy-weights",
                             pickled), pickled, "weights_only")


def test_wrong_action_shape_names_the_actor(root, tmp_path, capsys):
    class Flat(torch.nn.Module):
        def forward(self, score: torch.Tensor) -> torch.Tensor:
            return score.unsqueeze(-1).expand(score.shape + (7,))

    script = tmp_path / "flat.pt"
    actor_factories.save_script(Flat(), script)
    _one_line(capsys, _track(root, tmp_path / "o", "--policy", script, "--trust-code"), script,
              "(B, C, D, 10)")
