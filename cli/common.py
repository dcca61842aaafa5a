"""What every command shares: the Typer groups, the one-line error contract, and the parsers of
the options that several commands take, so that each is written one way everywhere:

* the store: ``--store/-s PATH`` (:func:`store_option`; commands that used to take it as a
  positional argument keep that form with a deprecation note, :func:`store_argument` +
  :func:`resolve_store`);
* ``--quiet/-q`` turns progress bars off (:func:`quiet_option`; the old
  ``--progress/--no-progress`` still works with a note, :func:`progress_option` + :func:`show_progress`);
* ``--image-size SIZE|HxW`` (:func:`image_size_option`, :func:`parse_image_size`): ``84`` or ``96x128``;
* cameras as a comma list or a repeated option, ``--cameras a,b`` or ``--cameras a --cameras b``
  (:func:`cameras_option`, :func:`parse_cameras`; renames ``CAMERA=NAME`` the same way, :func:`parse_renames`);
* ``key=value`` commands (``lps train``, ``lps eval``) refuse ``--key value`` with the right form
  (:func:`reject_dashed`).

Usage errors (a missing option, a bad value, an unknown command) are one line on stderr and exit
1, like every other error (:class:`LpsGroup`).

The command modules import the project's libraries inside the commands, not at the top:
``cli.main`` imports every command module, and ``import lpsdata`` alone pulls numpy (about
0.5 s on top of the 0.35 s that ``lps --help`` takes), ``lpstrain``'s stages torch (several
seconds).
"""

from __future__ import annotations

import functools
import inspect
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import typer
from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError  # typer >= 0.29 carries click
from typer.core import TyperGroup, TyperOption

F = TypeVar("F", bound=Callable[..., Any])

# Set by the top-level --debug flag (cli.main).
DEBUG = {"on": False}


def fail(message: str, code: int = 1) -> None:
    """Print one line to stderr and exit non-zero."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def note(message: str) -> None:
    """One informational line on stderr (deprecations), never on stdout."""
    typer.echo(f"note: {message}", err=True)


def user_errors(fn: F) -> F:
    """Turn user-caused failures into one line and a non-zero exit (a traceback with --debug)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

        try:
            return fn(*args, **kwargs)
        except (LpsError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError) as e:
            if DEBUG["on"]:
                raise
            msg = str(e)
            if isinstance(e, OSError) and e.filename and str(e.filename) not in msg:
                msg = f"{e.filename}: {msg}"
            fail(msg)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            sys.exit(130)

    return wrapper  # type: ignore[return-value]


# ---------------------------------------------------------------------------------- the app
def one_line_summaries(group: Any) -> None:
    """Give every command under ``group`` (recursively) that has no ``short_help`` the first
    paragraph of its docstring on one line. Typer's command lists keep a docstring's line breaks
    in rich mode, so a wrapped docstring would show its source's breaks in ``lps --help``."""
    for cmd in getattr(group, "commands", {}).values():
        if cmd.short_help is None and cmd.help:
            first = inspect.cleandoc(cmd.help).partition("\f")[0].split("\n\n")[0]
            cmd.short_help = " ".join(first.split())
        one_line_summaries(cmd)


class LpsGroup(TyperGroup):
    """The root command: a usage error (missing option, bad value, unknown command) is one line
    ``error: <command>: <what> (see <command> --help)`` on stderr with exit 1, instead of a
    framed box with exit 2. Command lists show each command's summary on one line
    (:func:`one_line_summaries`)."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        one_line_summaries(self)
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except NoArgsIsHelpError as e:  # `lps` or `lps ingest` alone: the help, not an error
            e.show()
            sys.exit(0)
        except UsageError as e:
            where = e.ctx.command_path if e.ctx is not None else "lps"
            what = " ".join(e.format_message().split()).rstrip(".")
            typer.echo(f"error: {where}: {what[:1].lower()}{what[1:]} (see {where} --help)", err=True)
            sys.exit(1)
        except ClickException as e:
            typer.echo(f"error: {' '.join(e.format_message().split())}", err=True)
            sys.exit(1)
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


# Typer's rich help prints a type column for every option, also `<bool>` for flags that take no
# value (`--quiet <bool>`); a flag's type is its name alone.
_display_type_rich = TyperOption.display_type_rich


def _flag_without_type(self: TyperOption, ctx: Any) -> str | None:
    return None if self.is_flag else _display_type_rich(self, ctx)


TyperOption.display_type_rich = _flag_without_type  # type: ignore[method-assign]


app = typer.Typer(
    name="lps",
    cls=LpsGroup,
    help=(
        "Latent Policy Steering: robot data from any source into one Zarr store with optical "
        "flow; pretrain a world model with flow as action, train a diffusion policy, a robust "
        "value function, and steer the policy at inference."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

ingest_app = typer.Typer(help="Read a source format into a store (one dataset per call).", no_args_is_help=True)
collect_app = typer.Typer(help="Collect scripted demonstrations in simulation, into a store.", no_args_is_help=True)
export_app = typer.Typer(help="Write a store dataset to another format.", no_args_is_help=True)
flow_app = typer.Typer(help="Precompute optical flow into a store; render it.", no_args_is_help=True)
wm_app = typer.Typer(help="Inspect a trained world model (open-loop predictions).", no_args_is_help=True)


def version() -> str:
    """The installed package's version (``lps --version``)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("lps")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown (not installed)"


# ---------------------------------------------------------------------------------- the store
STORE_HELP = "Path of the store (a .zarr directory)."


def store_option(help: str = STORE_HELP, required: bool = True) -> Any:
    """``--store/-s PATH``. With a positional :func:`store_argument` beside it, declare it
    ``required=False`` and call :func:`resolve_store`."""
    if not required:
        help = f"{help} Required (the positional STORE form is deprecated)."
    return typer.Option(... if required else None, "--store", "-s", help=help, metavar="PATH")


def store_argument() -> Any:
    """The deprecated positional store (``lps info STORE``), hidden from the help."""
    return typer.Argument(None, hidden=True, metavar="STORE", help="Deprecated: the store, now given with --store.")


def resolve_store(option: Path | None, positional: Path | None, command: str) -> Path:
    """The store of a command that takes ``--store`` and, deprecated, a positional ``STORE``."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    if positional is not None:
        if option is not None and Path(option) != Path(positional):
            raise LpsError(f"the store is given twice ({positional} and --store {option}): give it once, with --store")
        note(f"`lps {command} STORE` is deprecated: write `lps {command} --store STORE`")
        return Path(positional)
    if option is None:
        raise LpsError(f"lps {command}: missing option '--store' / '-s' (see lps {command} --help)")
    return Path(option)


# ---------------------------------------------------------------------------------- progress
def quiet_option() -> Any:
    """``--quiet/-q``: no progress bars."""
    return typer.Option(False, "--quiet", "-q", help="No progress bars.")


def progress_option() -> Any:
    """The deprecated ``--progress/--no-progress`` (hidden); resolve with :func:`show_progress`."""
    return typer.Option(None, "--progress/--no-progress", hidden=True, help="Deprecated: use --quiet.")


def show_progress(quiet: bool, progress: bool | None = None) -> bool:
    """Whether to draw progress bars, from ``--quiet`` and the deprecated ``--[no-]progress``."""
    if progress is not None:
        note("--no-progress is deprecated: write --quiet (-q)" if not progress
             else "--progress is deprecated: progress bars are shown unless --quiet")
        return progress and not quiet
    return not quiet


# ---------------------------------------------------------------------------------- image size
IMAGE_SIZE_METAVAR = "SIZE|HxW"


def parse_image_size(text: str | int, option: str = "--image-size") -> tuple[int, int]:
    """``84`` -> (84, 84); ``96x128`` -> (96, 128) as (H, W)."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+)\s*)?", str(text))
    if not m or int(m.group(1)) < 1 or (m.group(2) is not None and int(m.group(2)) < 1):
        raise LpsError(f"{option} {text!r}: expected SIZE or HxW (e.g. 84 or 96x128)")
    from lpsdata.schema import check_image_size  # not at the top: start-up time (module docstring)

    h = int(m.group(1))
    return check_image_size((h, int(m.group(2)) if m.group(2) else h), option)


def image_size_option(default: str | None, help: str) -> Any:
    """``--image-size SIZE|HxW`` (a string: parse it with :func:`parse_image_size`)."""
    return typer.Option(default, "--image-size", metavar=IMAGE_SIZE_METAVAR, help=f"{help} SIZE (square) or HxW, e.g. 84 or 96x128.")


def square_size(size: tuple[int, int], command: str) -> int:
    """The side of a square ``size``; an error for commands that store square images only."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    if size[0] != size[1]:
        raise LpsError(f"lps {command}: --image-size {size[0]}x{size[1]}: this command stores square images; give one size")
    return size[0]


# ---------------------------------------------------------------------------------- cameras
CAMERAS_METAVAR = "NAME[,NAME...]"


def cameras_option(help: str, name: str = "--cameras") -> Any:
    """A camera list: ``--cameras a,b`` or ``--cameras a --cameras b``; parse with :func:`parse_cameras`."""
    return typer.Option(None, name, metavar=CAMERAS_METAVAR, help=f"{help} A comma list, or repeat the option.")


def parse_cameras(values: str | Sequence[str] | None, option: str = "--cameras") -> list[str] | None:
    """Comma lists and repeated values -> one list of names in order (None when none given);
    an error for an empty name or a name given twice."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    if values is None:
        return None
    items = [values] if isinstance(values, str) else list(values)
    if not items:
        return None
    names = []
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                raise LpsError(f"{option} {','.join(items)!r}: empty camera name")
            if part in names:
                raise LpsError(f"{option} names camera {part!r} twice")
            names.append(part)
    return names


def parse_renames(values: str | Sequence[str] | None, option: str = "--camera-name") -> dict[str, str]:
    """``CAMERA=NAME`` pairs, comma-separated or repeated -> {camera: name}."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    out: dict[str, str] = {}
    for item in parse_cameras(values, option) or []:
        cam, sep, new = item.partition("=")
        if not sep or not cam.strip() or not new.strip():
            raise LpsError(f"{option} {item!r}: expected CAMERA=NAME, e.g. primary=agentview")
        out[cam.strip()] = new.strip()
    return out


# ---------------------------------------------------------------------------------- key=value commands
def reject_dashed(args: Sequence[str], command: str) -> None:
    """``lps train --stage policy`` -> an error that names the key=value form (``stage=policy``)."""
    from lpsdata.errors import LpsError  # not at the top: start-up time (module docstring)

    for i, a in enumerate(args):
        if not a.startswith("-") or a in ("-", "--"):
            continue
        key, sep, value = a.lstrip("-").partition("=")
        key, shown = key.replace("-", "_"), a
        if not sep:
            nxt = args[i + 1] if i + 1 < len(args) else None
            if nxt is not None and "=" not in nxt and not nxt.startswith("-"):
                value, shown = nxt, f"{a} {nxt}"
            else:
                value = "VALUE"
        raise LpsError(f"lps {command} takes key=value arguments: write {key}={value}, not {shown} (see lps {command} --help)")
