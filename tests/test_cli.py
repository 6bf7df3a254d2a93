"""The console script: one entry point, each subcommand importable with its own --help."""

import subprocess
import sys

import pytest

from server import cli


def test_top_level_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for words, _, _ in cli.COMMANDS:
        assert " ".join(words) in out


def test_unknown_command_is_an_error_that_shows_usage(capsys):
    assert cli.main(["fly-to-the-moon"]) == 2
    err = capsys.readouterr().err
    assert "unknown command" in err and "commands:" in err


@pytest.mark.parametrize("words", [c[0] for c in cli.COMMANDS], ids=lambda w: "-".join(w))
def test_each_subcommand_has_help(words):
    proc = subprocess.run([sys.executable, "-m", "server.cli", *words, "--help"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage: agentic-diffusion " + " ".join(words) in proc.stdout
