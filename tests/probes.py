"""Helpers of the safety probes (issue 28): a command run as a user runs it, its one-line error,
and the checksums of the user's files before and after."""

from __future__ import annotations

import hashlib
from pathlib import Path

from trackenv import cli


def md5_tree(folder) -> dict[str, str]:
    """``{relative path: md5}`` of every file under ``folder`` (empty when it does not exist)."""
    root = Path(folder)
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def run_cli(capsys, argv) -> tuple[int, str, str]:
    """``(exit status, stdout, stderr)`` of ``trackenv ARGV`` run in this process."""
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(capsys, argv, *needles, code: int = 2) -> str:
    """Run ``trackenv ARGV``: exit ``code``, exactly one line on stderr (``trackenv CMD:
    error: ...``, no traceback) holding every needle; returns the line."""
    status, _, err = run_cli(capsys, argv)
    lines = err.strip().splitlines()
    assert status == code, err
    assert len(lines) == 1 and lines[0].startswith(f"trackenv {argv[0]}: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])
    return lines[0]
