"""Entry point of the ``nmrf`` command.

Every command raises ``InputError`` for problems the user can fix; ``main`` turns it, and
click's usage errors, into one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import sys

import typer

try:  # typer >= 0.25 vendors click; older releases depend on it
    from typer._click import exceptions as click_exc
except ImportError:  # pragma: no cover
    from click import exceptions as click_exc

from nmrf import __version__
from nmrf.cli.conform_check import conform_check
from nmrf.cli.identify import identify
from nmrf.cli.ingest import ingest
from nmrf.cli.reach import reach
from nmrf.cli.simulate import simulate
from nmrf.cli.verify_trajectory import verify_trajectory
from nmrf.errors import InputError

app = typer.Typer(
    name="nmrf",
    help="Reachset-conformant human–robot collision models and impact-force verification "
         "(Liu & Althoff, ISO/TS 15066). SI units throughout: m, s, kg, N.",
    no_args_is_help=True,
    rich_markup_mode=None,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        print(f"nmrf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    pass


app.command("reach")(reach)
app.command("simulate")(simulate)
app.command("ingest")(ingest)
app.command("identify")(identify)
app.command("conform-check")(conform_check)
app.command("verify-trajectory")(verify_trajectory)


def _fail(message: str) -> None:
    print(f"nmrf: error: {message}", file=sys.stderr)
    sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    try:
        rv = app(args=argv, prog_name="nmrf", standalone_mode=False)
    except InputError as exc:
        _fail(str(exc))
    except click_exc.UsageError as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":   # bare `nmrf`: show the help, not an error
            print(exc.format_message(), file=sys.stderr)
            sys.exit(2)
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
        _fail(exc.format_message().replace("\n", " ") + hint)
    except (click_exc.Exit, typer.Exit) as exc:
        sys.exit(exc.exit_code)
    except (click_exc.Abort, typer.Abort, KeyboardInterrupt):
        print("nmrf: aborted", file=sys.stderr)
        sys.exit(130)
    except BrokenPipeError:
        sys.exit(1)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    main()
