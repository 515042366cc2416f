"""Every subcommand answers --help (CI runs this for each one)."""

import pytest

from app.cli import build_parser, main


def _subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_there_are_subcommands():
    assert "config" in _subcommands()


@pytest.mark.parametrize("command", _subcommands())
def test_every_subcommand_answers_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert command in capsys.readouterr().out


def test_user_error_is_one_sentence_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "x.toml"
    bad.write_text("[nope]\n")
    assert main(["config", "--check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "unknown section" in err and "Traceback" not in err
