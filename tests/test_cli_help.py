"""The command line explains itself: a help line for every command and option, --version."""

import argparse
from importlib.metadata import version

import pytest

from coupling.runs import cli


def _parsers():
    seen = {}

    orig = argparse.ArgumentParser.parse_args

    def capture(self, args=None, namespace=None):
        seen["root"] = self
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = capture
    try:
        with pytest.raises(SystemExit):
            cli.main([])
    finally:
        argparse.ArgumentParser.parse_args = orig
    root = seen["root"]
    subs = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    return root, subs


def test_every_command_and_option_has_a_help_line():
    root, subs = _parsers()
    commands = {c.dest: c.help for c in subs._choices_actions}
    assert set(commands) == {"run", "post", "case", "foam"}
    assert all(commands.values()), commands
    for name, parser in subs.choices.items():
        assert parser.description, name
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"gravelfoam {name}: {action.dest} has no help"


def test_version_is_the_installed_distributions(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"gravelfoam {version('gravelfoam')}"


def test_the_help_lists_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    out = capsys.readouterr().out
    for code in ("0", "2", "3", "4", "5", "128+"):
        assert f"\n  {code} " in out
