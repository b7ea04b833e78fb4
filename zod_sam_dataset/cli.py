"""The ``zod-sam`` command line (docs/format.md, "Command line").

Every feature owns its commands (options and handlers) in its ``commands`` module; this module only
wires them into one parser (with a "did you mean" for a mistyped flag, command or choice) and maps
errors to exit codes. Every command has ``--help``; bad usage or bad input ends with exit code 2 and
a one-line message on stderr, never a traceback. ``verify`` exits 1 when the folder does not match
its manifest. Building the parser imports no torch: each handler imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import traceback
from collections.abc import Sequence

from .builders import commands as builders_commands
from .errors import ZodSamError
from .evaluation import commands as evaluation_commands
from .log import configure_logging
from .model_zoo import commands as model_zoo_commands
from .sources.synthetic import commands as synthetic_commands
from .training import commands as training_commands
from .triage import commands as triage_commands
from .version import package_version

EXIT_USAGE = 2
#: A bug (an exception that is not a :class:`ZodSamError`): sysexits' EX_SOFTWARE.
EXIT_BUG = 70
BUG_REPORT = "zod-sam: internal error (a bug, not your input): please report it with the traceback above and the command line"
#: The features' command modules, in the order of ``zod-sam --help``; each has ``add_commands(subcommands)``.
COMMAND_MODULES = (synthetic_commands, builders_commands, evaluation_commands, model_zoo_commands, training_commands, triage_commands)


class _SuggestingParser(argparse.ArgumentParser):
    """argparse with a "did you mean" (``difflib``) for a mistyped flag, subcommand or choice.

    The message stays argparse's one line and exit code 2. Unrecognized arguments are refused by the
    (sub)parser that met them, which knows their intended flags (argparse would leave them to the top
    parser, which does not): so :meth:`parse_known_args` here never returns extras. Subparsers are of
    this class too (``add_subparsers`` makes its parsers of the parent's class).
    """

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            flags = [f for a in self._actions if a.help != argparse.SUPPRESS for f in a.option_strings]
            typed = [extra.split("=", 1)[0] for extra in extras if extra.startswith("-")]
            guesses = [match[0] for flag in typed if (match := difflib.get_close_matches(flag, flags, n=1))]
            hint = f" (did you mean {' '.join(guesses)}?)" if guesses else ""
            self.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return namespace, extras

    def _check_value(self, action, value):  # argparse's choice check (subcommands included), with a guess added
        choices = action.choices
        if choices is None or value in choices:
            return super()._check_value(action, value)
        match = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
        guess = f"; did you mean {match[0]!r}?" if match else ""
        raise argparse.ArgumentError(action, f"invalid choice: {value!r}{guess} (choose from {', '.join(map(repr, choices))})")


def make_parser() -> argparse.ArgumentParser:
    """The ``zod-sam`` argument parser."""
    parser = _SuggestingParser(prog="zod-sam", description="Build, check and describe the ZOD-SAM datasets.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="log progress to stderr: -v info, -vv debug (default: warnings only)"
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.add_commands(commands)
    return parser


def _one_line(error: BaseException) -> str:
    """The first line of an error's message (its type name when it has none)."""
    text = str(error)
    return text.splitlines()[0] if text.strip() else type(error).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``zod-sam``; returns the exit code.

    Exit codes: 0 success; 1 ``verify`` found mismatches; 2 bad usage or bad input (argparse errors and
    every :class:`ZodSamError`, one line on stderr); 70 a bug (any other exception: its traceback and a
    request to report it); 130 interrupted. An ``OSError`` that no library code wrapped (a path the
    user gave that cannot be read or written, a full disk) is reported as one line too, naming the file.
    """
    args = make_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        return args.handler(args)
    except ZodSamError as error:
        print(f"zod-sam: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        where = f"{error.filename}: " if error.filename and str(error.filename) not in str(error) else ""
        print(f"zod-sam: error: {where}{_one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        hint = " (continue with --resume)" if args.command in ("build", "train") else ""
        print(f"zod-sam: interrupted{hint}", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - anything else is a bug: show it in full
        traceback.print_exc()
        print(BUG_REPORT, file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
