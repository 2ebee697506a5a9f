"""`tdcr-mdn COMMAND --help`: every command has a description, every option a help text, and an
option that is not required says its default (the schema's, read when help is shown)."""

from __future__ import annotations

import argparse

import pytest

from tdcr_mdn.cli import build_parser, main
from tdcr_mdn.schema import pipeline_config


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.mark.parametrize("name", list(_commands()))
def test_every_command_and_option_is_described(name):
    command = _commands()[name]
    assert command.description, f"{name}: no description"
    one_of = {a for g in command._mutually_exclusive_groups if g.required for a in g._group_actions}
    for action in command._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        what = f"{name} {'/'.join(action.option_strings) or action.dest}"
        assert action.help, f"{what}: no help"
        optional = action.option_strings and not action.required and action not in one_of
        if optional and not isinstance(action, argparse._StoreTrueAction) and not action.choices:
            assert "default" in action.help, f"{what}: no default in its help"


def test_train_help_shows_the_schema_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    train = pipeline_config()["train"]
    assert f"(default: {train['epochs']})" in text
    assert f"Adam's step size, in (0, 1] (default: {train['learning_rate']})" in text
    assert f"before stopping (default: {train['patience']})" in text
    assert "{schema:" not in text
