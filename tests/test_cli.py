"""The ``trackenv`` entry point: ``--version``, the top-level help text, command dispatch."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

import trackenv
from trackenv import cli


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"trackenv {trackenv.__version__}"


def test_top_level_help_is_plain_text(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "``" not in text and ":func:" not in text and ":mod:" not in text  # no RST
    assert "trackenv COMMAND --help" in text and "--version" in text
    for name, help_text in cli.COMMANDS.items():
        assert re.search(rf"^\s+{name}\s+{re.escape(help_text.split()[0])}", text, re.M), name


def test_version_imports_no_command_module():
    code = ("import sys; from trackenv import cli\n"
            "try:\n    cli.main(['--version'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith('trackenv.commands.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_missing_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2
    assert "COMMAND" in capsys.readouterr().err
