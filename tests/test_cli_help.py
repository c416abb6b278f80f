"""``ptc --help`` lists the commands without importing them (issue 16): the listing is ptc.cli.SUMMARIES,
which must say what each command's own help says."""

from __future__ import annotations

import importlib
import subprocess
import sys

from click.testing import CliRunner

from ptc.cli import COMMANDS, SUMMARIES, main


def test_summaries_are_the_commands_own_first_sentences():
    for name, module in COMMANDS.items():
        command = importlib.import_module(module).command
        assert command.get_short_help_str(limit=1000) == SUMMARIES[name], name


def test_help_lists_every_command():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    listed = [line.split()[0] for line in result.output.split("Commands:")[1].splitlines() if line.strip()]
    assert listed == list(COMMANDS)


def test_help_imports_no_command_and_nothing_heavy():
    probe = ("import sys\n"
             "from ptc.cli import main\n"
             "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
             "heavy = sorted(m for m in sys.modules if m.startswith('ptc.cli.') or m.split('.')[0] in "
             "('numpy', 'rawpy', 'astropy', 'matplotlib', 'scipy', 'tifffile'))\n"
             "print('LOADED', heavy)\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("LOADED []"), out
