"""bench/: every script runs as written (``python -m bench.NAME`` from the repository root), says
that command in its docstring and is indexed in ``bench/README.md``."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import TrackTable, write_tracking

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.stem for p in (REPO / "bench").glob("*.py") if p.stem != "__init__")

# every script's --help in one interpreter, as ``python -m`` runs it (runpy's __main__)
_HELP_ALL = """
import contextlib, io, runpy, sys
for name in sys.argv[1:]:
    sys.argv = [f"bench.{name}", "--help"]
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            runpy.run_module(f"bench.{name}", run_name="__main__", alter_sys=True)
        code = None
    except SystemExit as exc:
        code = exc.code
    print(name, code, out.getvalue().startswith("usage:"))
"""


def _run(args, **kw):
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=900, **kw)


def test_every_script_names_its_command_and_is_indexed():
    index = (REPO / "bench" / "README.md").read_text(encoding="utf-8")
    for name in SCRIPTS:
        doc = ast.get_docstring(ast.parse((REPO / "bench" / f"{name}.py").read_text()))
        assert f"python -m bench.{name}" in doc, name
        assert f"| `{name}` |" in index, name


def test_every_script_runs_its_help_as_a_module_from_the_repository_root():
    proc = _run(["-c", _HELP_ALL, *SCRIPTS])
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line.split() for line in proc.stdout.splitlines()]
    assert rows == [[name, "0", "True"] for name in SCRIPTS]


def test_diff_reference_runs_as_written_on_two_folders(tmp_path):
    """``python -m bench.diff_reference A B --tol 0`` itself (a real ``-m`` run): a result
    folder against a copy with renumbered ids agrees box for box."""
    n = 6
    table = TrackTable(
        frame=np.repeat(np.arange(3), 2), track_id=np.tile([1, 2], 3),
        type=np.array(["Car"] * n, dtype=object), truncation=np.zeros(n), occlusion=np.zeros(n),
        alpha=np.zeros(n), box2d=np.zeros((n, 4)),
        box3d=np.column_stack([np.full((n, 3), [1.5, 1.8, 4.2]), np.arange(n) * 3.0,
                               np.zeros(n), np.full(n, 10.0), np.zeros(n)]),
        score=np.linspace(0.9, 0.4, n),
    )
    for name, offset in (("ours", 0), ("reference", 7)):
        write_tracking(tmp_path / name / "0000.txt",
                       dataclasses.replace(table, track_id=table.track_id + offset))
    proc = _run(["-m", "bench.diff_reference", str(tmp_path / "ours"),
                 str(tmp_path / "reference"), "--tol", "0"])
    assert proc.returncode == 0, proc.stderr
    assert "agree 6 " in proc.stdout and "id-conflicts 0" in proc.stdout
