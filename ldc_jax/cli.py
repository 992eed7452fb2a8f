"""Flag parsing for every command, all with absl: the config commands (``train.py``, ``eval.py``,
``python -m ldc_jax.experiments``, ``enhance train``) and, through ``parse_command``, the rest.

ml_collections applies ``--config.a.b=value`` while absl parses the command line. A value
of the wrong type comes back as absl's one-line "Flags parsing error", but a field that
does not exist escapes as a ``KeyError`` or ``AttributeError`` traceback thirty lines long.
``parse_flags`` turns both into one line and exit status 2; ``input_errors_in_one_line``
does the same for bad data met later (exit status 1). Without ``--config`` on the
command line, ml_collections already loads the default file and applies the overrides
when the flag is defined, so ``define_config_file`` does the same there.
"""

from __future__ import annotations

import contextlib
import sys
import types
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NoReturn

from absl import flags
from ml_collections import config_flags

from ldc_jax.data.image_io import DataError


def config_override_error(error: BaseException, argv: Sequence[str]) -> str:
    """The one-line message for an override that names no field of the config.

    ml_collections raises a ``KeyError`` whose message is the quoted key with a suggestion
    on a second line, sometimes wrapped in an ``AttributeError``; this unwraps it to one
    line and names the overrides on the command line, since the error does not say which.
    """
    while error.args and isinstance(error.args[0], BaseException):
        error = error.args[0]
    text = error.args[0] if error.args and isinstance(error.args[0], str) else str(error)
    text = " ".join(part.strip() for part in text.splitlines())
    overrides = [a.split("=", 1)[0] for a in argv[1:] if a.startswith("--config.")]
    where = f" (overrides given: {', '.join(overrides)})" if overrides else ""
    return f"no such config field: {text}{where}"


def last_line(error: BaseException) -> str:
    """The last non-empty line of an error's message: where libraries that explain over
    several lines (ml_collections loading a file, torch's unpickler) put the cause."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _config_file(argv: Sequence[str]) -> str | None:
    """The value of ``--config`` on the command line (``--config=F`` or ``--config F``), if any."""
    for i, arg in enumerate(argv):
        if arg.startswith("--config="):
            return arg.split("=", 1)[1]
        if arg == "--config" and i + 1 < len(argv):
            return argv[i + 1]
    return None


def print_error(program: str, message: object, status: int) -> int:
    """Print ``PROGRAM: error: MESSAGE`` to stderr (one line) and return ``status``, for a
    ``main`` that returns its exit status."""
    print(f"{program}: error: {message}", file=sys.stderr)
    return status


def exit_with(program: str, message: str, status: int = 2) -> NoReturn:
    """Print ``PROGRAM: error: MESSAGE`` to stderr and exit with ``status``."""
    sys.exit(print_error(program, message, status))


@contextlib.contextmanager
def input_errors_in_one_line(program: str) -> Iterator[None]:
    """Inside, a ``DataError`` (unreadable or inconsistent data) or a missing file ends the
    program with its message on one line and exit status 1; other errors keep their traceback."""
    try:
        yield
    except (DataError, FileNotFoundError) as e:
        exit_with(program, str(e), status=1)


REPO_ROOT = Path(__file__).resolve().parents[1]


def define_config_file(name: str, default: str, help_string: str, **kwargs) -> flags.FlagHolder:
    """``config_flags.DEFINE_config_file``, with a misspelt override of the default file in one line.

    The files under ``configs/`` import each other as ``configs.*``, and the defaults are
    written relative to the repository root; both are made to work from any directory.
    """
    if (REPO_ROOT / "configs").is_dir():
        if str(REPO_ROOT) not in sys.path:
            sys.path.append(str(REPO_ROOT))
        if not Path(default).is_absolute() and not Path(default).exists() and (REPO_ROOT / default).exists():
            default = str(REPO_ROOT / default)
    try:
        return config_flags.DEFINE_config_file(name, default, help_string, **kwargs)
    except (KeyError, AttributeError) as e:
        argv = kwargs.get("sys_argv") or sys.argv
        exit_with(Path(argv[0]).name, f"{config_override_error(e, argv)}; the fields are those of {default}")


def parse_flags(argv: list[str], flag_values: flags.FlagValues = flags.FLAGS) -> list[str]:
    """Parse ``argv`` (program name first) into ``flag_values``; on bad input print one line and exit 2.

    Use as ``app.run(main, flags_parser=parse_flags)``. Returns the arguments absl leaves.
    """
    program = Path(argv[0]).name if argv else "ldc_jax"
    try:
        rest = flag_values(argv)
        if "config" in flag_values:
            # ml_collections defers a config file that fails to load until the config is first read.
            _ = flag_values["config"].value.get
        return rest
    except OSError as e:
        given = _config_file(argv)
        message = f"{f'--config={given}' if given else 'the default --config'}: {last_line(e) or e}"
    except flags.Error as e:
        message = f"{' '.join(str(e).split())} (--help lists the flags)"  # absl lists missing flags one per line
    except (KeyError, AttributeError) as e:  # ml_collections: an override of a field that is not there
        if isinstance(e, AttributeError) and "get_config" in str(e):
            exit_with(program, f"--config={_config_file(argv) or '(default)'}: the file defines no get_config()")
        message = config_override_error(e, argv)
        config_file = _config_file(argv)  # without --config, define_config_file has already reported it
        if config_file:
            message += f"; the fields are those of {config_file}"
    exit_with(program, message)


def parse_command(program: str, description: str, flag_values: flags.FlagValues,
                  argv: Sequence[str] | None = None) -> types.SimpleNamespace:
    """Parse a command's own flags (``argv`` without the program name; None: ``sys.argv[1:]``).

    The commands that take no config define their flags on a private ``FlagValues``
    (so importing several of them defines nothing twice) and parse it here: ``--help``
    prints the description and the flags and exits 0; a bad flag, a missing required one
    or a stray positional argument is one line naming ``program``, exit status 2. Returns
    the values by name, ``-`` read as ``_`` (``--flip-tta`` is ``.flip_tta``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--help" in argv or "-h" in argv:
        print(f"usage: {program} [flags]\n\n{description}\n\n{flag_values.get_help(include_special_flags=False)}")
        sys.exit(0)
    rest = parse_flags([program, *argv], flag_values)
    if len(rest) > 1:
        exit_with(program, f"unexpected argument(s): {' '.join(rest[1:])} (--help lists the flags)")
    return types.SimpleNamespace(**{name.replace("-", "_"): flag_values[name].value for name in flag_values})


__all__ = ["config_override_error", "define_config_file", "exit_with", "input_errors_in_one_line", "last_line",
           "parse_command", "parse_flags", "print_error"]
