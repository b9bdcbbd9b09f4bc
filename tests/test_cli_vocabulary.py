"""One vocabulary on the command line: exit codes in every --help, whole summaries, one error
style, `spec CMD`, --target everywhere (old names kept), and readable errors for the usual
mistakes (HOST:PORT for a serial board, a file that is no capture, odd hex digits)."""
from pathlib import Path

import click
import pytest

from tetra_conformance.conformance.cli import _register, cli, main

README = Path(__file__).resolve().parent.parent / "README.md"


def _commands(group, path=()):
    for name, cmd in group.commands.items():
        yield (*path, name), cmd
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*path, name))


def test_every_help_gives_the_exit_codes(capsys):
    _register()
    missing = []
    for path, _ in _commands(cli):
        assert main([*path, "--help"]) == 0
        if "Exit" not in capsys.readouterr().out:
            missing.append(" ".join(path))
    assert not missing


def test_each_command_imports_only_its_own_module():
    """`cli` imports a command's module when it runs (start-up is part of every command's
    time): the table of where each lives must name the module that defines it."""
    from tetra_conformance.conformance import cli as package
    _register()
    for name, cmd in cli.commands.items():
        assert package._HOME.get(name) == cmd.callback.__module__.rsplit(".", 1)[-1], name


def test_the_top_level_help_does_not_cut_summaries(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "..." not in out.split("Commands:")[1] and "Exit codes everywhere" in out


def test_usage_errors_in_one_style(capsys):
    assert main(["check", "drive", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert "error: No such option '--bogus'" in err and "Error:" not in err and "Usage:" in err


def test_spec_shows_one_command(capsys):
    assert main(["spec", "BE"]) == 0
    out = capsys.readouterr().out
    assert "BE (drive board)" in out and "left: decimal ASCII -1500..1500 mm/s" in out
    assert main(["spec", "be"]) == 2
    assert "did you mean BE?" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["check", "power", "--target", "10.0.0.1:5100"],
                                  ["fuzz", "drive", "--target", "robot.local:4000"],
                                  ["record", "drive", "--device", "10.0.0.1:5100", "-o", "x.mcap"]])
def test_host_port_for_a_serial_board_gets_a_hint(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert f"give socket://{argv[3]}" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_readable_errors_for_a_non_capture_and_odd_hex(capsys):
    assert main(["replay", str(README)]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP file: it starts with '# tetra-conf'" in err and "invalid magic" not in err
    assert main(["decode", "0243470"]) == 2
    assert "7 hex digits, an odd number" in capsys.readouterr().err


def test_the_readme_closes_every_code_block():
    fences = [line for line in README.read_text().splitlines() if line.startswith("```")]
    assert len(fences) % 2 == 0
    opened = fences[::2]
    assert all(f != "```" for f in opened), "a block opens with a bare ``` (an earlier one was never closed)"
