"""The hostile / careless-user probes of issue 16, run against the CLI and the learners; prints a
Markdown table ``probe | exit | first stderr line | inputs intact`` (``bench/safety_probes.md``).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.safety_probes [--work /tmp/safety-probes]

Everything is written under ``--work`` (a fresh folder) and ``WORK/../x`` (the victim of the
``../../x/seqA`` probe); nothing else is touched.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from trackenv.data.v2v4real import (
    DetectionTable,
    SeqMapEntry,
    write_detections,
    write_seqmap,
)

REPO = Path(__file__).resolve().parents[1]


class _Hostile:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


def _layout(work: Path) -> Path:
    rows = [[f, 2, 0, 0, 0, 0, 0.5 + 0.02 * f, 1.6, 1.9, 4.3, 5.0 + 0.5 * f + 15 * o, -1.0, 10.0,
             0.05, 0.0] for f in range(20) for o in range(2)]
    v = np.asarray(rows, dtype=np.float64)
    det = work / "det"
    write_detections(det / "0000.txt", DetectionTable(
        v[:, 0].astype(np.int64), v[:, 1].astype(np.int64), v[:, 2:6], v[:, 6], v[:, 7:14],
        v[:, 14]))
    write_seqmap(det / "seqmap.txt", [SeqMapEntry("0000", 0, 19)])
    return det


def _probes(work: Path, det: Path) -> list[tuple[str, list[str]]]:
    """``(name, argv)``; files the probes need are written here."""
    tk = [sys.executable, "-m", "trackenv"]
    (work / "abs.txt").write_text(f"{work / 'victim' / 'seqB'} empty 000000 000019\n")
    (work / "dotdot.txt").write_text("../../x/seqA empty 000000 000019\n")
    (work / "big.txt").write_text("0000 empty 000000 99999999999\n")
    for name, override in (("first_id", "first_id: 100000000000000000000000"),
                           ("neg_id", "first_id: -3"), ("capacity", "capacity: 100000000000"),
                           ("r_diag", "r_diag: [1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300, 1.0e-300,"
                                      " 1.0e-300, 1.0e-300]")):
        (work / f"{name}.yaml").write_text(f"preset: dmstrack\noverrides:\n  {override}\n")
    (work / "empty.pt").write_bytes(b"")
    (work / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    torch.save({"x": _Hostile(work / "RAN")}, work / "pickle.pt")
    run_dir = work / "ppo_run"
    run_dir.mkdir()
    torch.save({"format": "trackenv.learner_checkpoint/2", "x": _Hostile(work / "RAN")},
               run_dir / "last.pt")
    bad_det = work / "bad_det"
    shutil.copytree(det, bad_det)
    with open(bad_det / "0000.txt", "a") as fh:
        fh.write("19,2,0,0,0,0,nan,1.6,1.9,4.3,5.0,-1.0,10.0,0.05,0.0\n")
    track = [*tk, "track", "--detections", str(det)]
    tiny = ("data={source: synthetic, synth_sequences: 1, synth_val_sequences: 1,"
            " synth_frames: 12}")
    return [
        ("track --out = the detections folder", [*track, "--out", str(det)]),
        ("track --out ''", [*track, "--out", ""]),
        ("track --out inside the detections", [*track, "--out", str(det / "sub")]),
        ("seqmap name /abs/seqB", [*track, "--seqmap", str(work / "abs.txt"), "--out",
                                   str(work / "o1")]),
        ("seqmap name ../../x/seqA", [*track, "--seqmap", str(work / "dotdot.txt"), "--out",
                                      str(work / "o2")]),
        ("seqmap range 0..99999999999", [*track, "--seqmap", str(work / "big.txt"), "--out",
                                         str(work / "o3")]),
        *[(f"--config {k}", [*track, "--config", str(work / f"{k}.yaml"), "--out",
                              str(work / "o4")])
          for k in ("first_id", "neg_id", "capacity", "r_diag")],
        *[(f"--policy {k}.pt", [*track, "--preset", "dmstrack", "--policy",
                                 str(work / f"{k}.pt"), "--out", str(work / "o5")])
          for k in ("empty", "random", "pickle")],
        ("detection score nan", [*tk, "track", "--detections", str(bad_det), "--out",
                                  str(work / "o6")]),
        ("eval --json DIR", [*tk, "eval", "--tracks", str(work / "ok"), "--labels",
                             str(work / "labels"), "--json", str(work / "figures")]),
        ("plot --out DIR", [*tk, "plot", "--data", str(work / "synth"), "--out",
                            str(work / "figures")]),
        ("ppo --resume hostile last.pt", [sys.executable, "-m", "learners.ppo", "--config",
                                          str(REPO / "configs" / "ppo_synthetic.yaml"),
                                          "--out-dir", str(run_dir), "--resume",
                                          "--iterations", "0", "--no-progress", "--set", tiny]),
    ]


def _setup(work: Path, det: Path, env: dict) -> None:
    """A result folder ``ok`` of ``det``, its labels (the results without the score column),
    a tiny synthetic data set ``synth`` and an empty folder ``figures``."""
    tk = [sys.executable, "-m", "trackenv"]
    subprocess.run([*tk, "track", "--detections", str(det), "--out", str(work / "ok")], env=env,
                   capture_output=True, check=True)
    (work / "labels").mkdir()
    shutil.copy(det / "seqmap.txt", work / "labels" / "seqmap.txt")
    lines = [" ".join(t.split()[:17]) for t in (work / "ok" / "0000.txt").read_text().splitlines()]
    (work / "labels" / "0000.txt").write_text("\n".join(lines) + "\n")
    subprocess.run([*tk, "synth", "--out", str(work / "synth"), "--sequences", "1", "--frames",
                    "8", "--splits", "test"], env=env, capture_output=True, check=True)
    (work / "figures").mkdir()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/tmp/safety-probes/w")
    work = Path(parser.parse_args().work)
    shutil.rmtree(work.parent / "x", ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    det = _layout(work)
    # victims: detection files the hostile sequence names point at (read, then overwritten on
    # main); ../../x/seqA from W/det and W/o2 is W/../x/seqA
    for victim in (work / "victim" / "seqB.txt", work.parent / "x" / "seqA.txt"):
        victim.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(det / "0000.txt", victim)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    _setup(work, det, env)
    pristine = work / "pristine"
    shutil.copytree(det, pristine / "det")
    shutil.copytree(work / "victim", pristine / "victim")
    shutil.copytree(work.parent / "x", pristine / "x")
    print("| probe | exit | stderr (first line) | inputs intact |\n|---|---|---|---|")
    for name, argv in _probes(work, det):
        for sub, at in (("det", work), ("victim", work), ("x", work.parent)):
            shutil.rmtree(at / sub)  # every probe starts from the same inputs
            shutil.copytree(pristine / sub, at / sub)
        before = (_digest(det), _digest(work / "victim"), _digest(work.parent / "x"))
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=REPO)
        lines = proc.stderr.strip().splitlines()
        first = lines[0] if lines else ""
        first = first.replace(str(work), "W").replace("|", "\\|")
        if len(lines) > 1:
            first += f" (+{len(lines) - 1} lines)"
        intact = before == (_digest(det), _digest(work / "victim"), _digest(work.parent / "x"))
        ran = " **payload ran**" if (work / "RAN").exists() else ""
        print(f"| {name} | {proc.returncode} | {first[:150]} | {'yes' if intact else 'NO'}{ran} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
