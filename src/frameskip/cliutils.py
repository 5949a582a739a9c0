"""What every FrameSkip command shares: parameter types and the one path that turns library
errors into one-line command-line errors (never a traceback, never ``Aborted!``).

- :data:`RATIOS`: a click type for retention-ratio lists (``0.1,0.2,1.0`` or ``"0.1 0.2"``);
  each value must be in (0, 1].
- :data:`INTS`: a click type for integer lists (``6`` or ``-1,13``), e.g. gripper dims.
- :func:`friendly_errors`: a context manager; :class:`FriendlyGroup` (a click group whose
  subcommands run inside it) and :func:`friendly` (a decorator for a single command).
  An optional dependency that is missing becomes :class:`MissingExtraError`: one line
  naming what needs it and the ``pip install 'frameskip[EXTRA]'``, exit status 2.
- :class:`NeedsExtras`: a click command class whose optional packages are checked before
  its arguments, so a missing extra is said before a missing ``--out``.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

import click

from frameskip.extras import missing_all, missing_extra
from frameskip.validation import check_ratio

F = TypeVar("F", bound=Callable[..., Any])


class _NumberList(click.ParamType):
    """Comma- or space-separated numbers; a list or tuple (a default) passes through."""

    def __init__(self, name: str, cast: Callable[[str], Any], example: str) -> None:
        self.name = name
        self.cast = cast
        self.example = example

    def parse(self, value: Any) -> list:
        if isinstance(value, (list, tuple)):
            return list(value)
        return [self.cast(x) for x in str(value).replace(",", " ").split()]

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None):
        try:
            values = self.parse(value)
        except ValueError:
            self.fail(f"expected {self.name} like {self.example}, got {value!r}", param, ctx)
        if not values:
            self.fail(f"expected at least one value like {self.example}", param, ctx)
        return values


class RatioList(_NumberList):
    """Retention ratios: numbers in (0, 1]."""

    def __init__(self) -> None:
        super().__init__("numbers", float, "'0.1,0.2,1.0'")

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None):
        values = super().convert(value, param, ctx)
        try:
            return [check_ratio(v) for v in values]
        except ValueError as err:
            self.fail(str(err), param, ctx)


class GripperDims(_NumberList):
    """Gripper action dims (integers, negative from the end), or ``none``: an empty list,
    which scores without a gripper."""

    def __init__(self) -> None:
        super().__init__("integers", int, "'6', '-1,13' or 'none'")

    def parse(self, value: Any) -> list:
        if isinstance(value, str) and value.strip().lower() == "none":
            return []
        return super().parse(value)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None):
        if isinstance(value, str) and value.strip().lower() == "none":
            return []
        return super().convert(value, param, ctx)


RATIOS = RatioList()
INTS = _NumberList("integers", int, "'6' or '-1,13'")
GRIPPER_DIMS = GripperDims()


def error_message(err: BaseException) -> str:
    """The message of ``err`` as written: a ``KeyError`` is not quoted, nothing is stripped."""
    if isinstance(err, KeyError) and len(err.args) == 1 and isinstance(err.args[0], str):
        return err.args[0]
    text = str(err)
    return text if text else type(err).__name__


# Errors that mean "bad input or a bad file", reported in one line. OSError covers missing,
# unreadable and truncated files; EOFError a truncated array (click would print "Aborted!").
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, KeyError, OSError, EOFError)


class MissingExtraError(click.ClickException):
    """The command needs an optional dependency this installation lacks: one line (what
    needs it, the ``pip install`` that brings it), exit status 2 like a usage error."""

    exit_code = 2


def command_name(ctx: click.Context | None = None) -> str:
    """The running command as typed, e.g. ```frameskip score``` (quoted with backticks)."""
    ctx = ctx or click.get_current_context(silent=True)
    if ctx is None:
        return "this command"
    path = ctx.command_path
    if isinstance(ctx.command, click.Group) and ctx.invoked_subcommand:
        path = f"{path} {ctx.invoked_subcommand}"
    return f"`{path}`"


@contextlib.contextmanager
def friendly_errors(
    hint_for_import: str | None = None, ctx: click.Context | None = None
) -> Iterator[None]:
    """Turn the library's input errors into ``click.ClickException`` (exit code 1, one line)
    and a missing optional dependency into :class:`MissingExtraError` (exit code 2, one line).

    ``hint_for_import``: appended to any other ``ImportError`` (else it propagates: a broken
    installation, not a missing extra). ``ctx``: the context that names the command in a
    missing-extra message (default: the current one).
    """
    try:
        yield
    except click.ClickException:
        raise
    except USER_ERRORS as err:
        raise click.ClickException(error_message(err)) from None
    except ImportError as err:
        missing = missing_extra(err, command_name(ctx))
        if missing is not None:
            raise MissingExtraError(str(missing)) from None
        if hint_for_import is None:
            raise
        raise click.ClickException(f"{err} ({hint_for_import})") from None


class NeedsExtras(click.Command):
    """A command that needs optional packages (``needs``: top-level module names, keys of
    :data:`~frameskip.extras.EXTRA_OF`): when any is missing, it stops with one
    :class:`MissingExtraError` line naming all of them before its arguments are parsed (a
    missing required option is not reported first); ``--help`` still works."""

    def __init__(self, *args: Any, needs: Sequence[str] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.needs = tuple(needs)

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if not set(args) & set(ctx.help_option_names):
            message = missing_all(self.needs, command_name(ctx))
            if message is not None:
                raise MissingExtraError(message)
        return super().parse_args(ctx, args)


class FriendlyGroup(click.Group):
    """A group whose subcommands report input errors in one line (see :func:`friendly_errors`)."""

    def invoke(self, ctx: click.Context) -> Any:
        with friendly_errors(ctx=ctx):
            return super().invoke(ctx)


def friendly(hint_for_import: str | None = None) -> Callable[[F], F]:
    """Decorator: run one command inside :func:`friendly_errors` (for commands that are also
    invoked on their own, outside a :class:`FriendlyGroup`)."""

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with friendly_errors(hint_for_import):
                return fn(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return wrap
