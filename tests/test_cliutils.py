import sys

import click
import pytest
from click.testing import CliRunner

from frameskip.cliutils import (
    INTS,
    RATIOS,
    FriendlyGroup,
    NeedsExtras,
    error_message,
    friendly,
)
from frameskip.extras import require


@click.command()
@click.option("--ratios", type=RATIOS, default="0.1,1.0")
@click.option("--dims", type=INTS, default=None)
def echo(ratios, dims):
    click.echo(f"{ratios} {dims}")


@pytest.mark.parametrize(
    "args, shown",
    [
        ([], "[0.1, 1.0] None"),
        (["--ratios", "0.2 0.5,1"], "[0.2, 0.5, 1.0] None"),
        (["--dims", "-1,6"], "[0.1, 1.0] [-1, 6]"),
    ],
)
def test_lists_parse(args, shown):
    result = CliRunner().invoke(echo, args)
    assert result.exit_code == 0, result.output
    assert result.output.strip() == shown


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ratios", "0.2,x"], "expected numbers like '0.1,0.2,1.0', got '0.2,x'"),
        (["--ratios", "1.2"], "retention ratio must be in (0, 1], got 1.2"),
        (["--ratios", " , "], "expected at least one value"),
        (["--dims", "1.5"], "expected integers like '6' or '-1,13', got '1.5'"),
    ],
)
def test_bad_lists_are_usage_errors(args, message):
    result = CliRunner().invoke(echo, args)
    assert result.exit_code == 2 and message in result.output


def test_error_message_keeps_the_text_as_written():
    assert error_message(KeyError("episode 3 of 'cache'")) == "episode 3 of 'cache'"
    assert error_message(ValueError("name 'x'")) == "name 'x'"
    assert error_message(KeyError(3)) == "3"
    assert error_message(EOFError()) == "EOFError"


@click.group(cls=FriendlyGroup)
def group():
    pass


@group.command()
@click.argument("kind")
def fail(kind):
    errors = {
        "value": ValueError("bad value 'v'"),
        "key": KeyError("no key 'k'"),
        "os": PermissionError(13, "Permission denied", "/x"),
        "eof": EOFError("No data left in file"),
    }
    raise errors[kind]


@pytest.mark.parametrize(
    "kind, message",
    [
        ("value", "Error: bad value 'v'\n"),
        ("key", "Error: no key 'k'\n"),
        ("os", "Error: [Errno 13] Permission denied: '/x'\n"),
        ("eof", "Error: No data left in file\n"),
    ],
)
def test_a_group_reports_input_errors_in_one_line(kind, message):
    result = CliRunner().invoke(group, ["fail", kind])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)
    assert result.output == message


def test_programming_errors_are_not_hidden():
    @click.command()
    @friendly()
    def broken():
        raise TypeError("a bug")

    result = CliRunner().invoke(broken, [])
    assert isinstance(result.exception, TypeError)


def test_import_errors_get_the_hint():
    @click.command()
    @friendly("pip install 'frameskip[report]'")
    def needs_extra():
        raise ImportError("No module named 'matplotlib'")

    result = CliRunner().invoke(needs_extra, [])
    assert result.exit_code == 1
    assert "No module named 'matplotlib' (pip install 'frameskip[report]')" in result.output


@group.command("needs")
@click.argument("what")
def needs(what):
    if what == "torch":
        raise ModuleNotFoundError("No module named 'torch'", name="torch")
    if what == "required":
        require("no_such_module", "report", "plotting")
    raise ModuleNotFoundError("No module named 'no_such_module'", name="no_such_module")


@pytest.mark.parametrize(
    "what, message",
    [
        ("torch", "Error: `group needs` needs torch: pip install 'frameskip[torch]'\n"),
        ("required", "Error: plotting needs no_such_module: pip install 'frameskip[report]'\n"),
    ],
)
def test_a_missing_extra_is_one_line_and_a_usage_error(what, message):
    result = CliRunner().invoke(group, ["needs", what])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert result.output == message


def test_a_missing_module_that_is_no_extra_is_not_hidden():
    result = CliRunner().invoke(group, ["needs", "other"])
    assert isinstance(result.exception, ModuleNotFoundError)


def test_a_single_command_names_itself_in_the_message(monkeypatch):
    import sys

    @click.command("plot")
    @friendly()
    def plot():
        import matplotlib.pyplot  # noqa: F401

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    result = CliRunner().invoke(plot, [])
    assert result.exit_code == 2
    assert result.output == "Error: `plot` needs matplotlib: pip install 'frameskip[report]'\n"


@click.group(cls=FriendlyGroup)
def tool():
    pass


@tool.command(cls=NeedsExtras, needs=["matplotlib", "h5py"])
@click.option("--out", required=True)
def draw(out):
    click.echo(f"drew {out}")


def test_a_missing_extra_is_said_before_a_missing_option(monkeypatch):
    assert CliRunner().invoke(tool, ["draw", "--out", "x"]).output == "drew x\n"
    missing = CliRunner().invoke(tool, ["draw"])
    assert missing.exit_code == 2 and "Missing option '--out'" in missing.output
    monkeypatch.setitem(sys.modules, "h5py", None)  # as uninstalled
    for args in (["draw"], ["draw", "--out", "x"]):
        result = CliRunner().invoke(tool, args)
        assert result.exit_code == 2
        assert result.output == "Error: `tool draw` needs h5py: pip install 'frameskip[data]'\n"
    helped = CliRunner().invoke(tool, ["draw", "--help"])
    assert helped.exit_code == 0 and "--out" in helped.output
