"""Entry point of the ``nmrf`` command.

The error contract lives here, in one place. Library code raises ``InputError`` for problems the
user can fix (naming the file or the setting, never a CLI flag); click's usage errors come from
typer. ``main`` turns both into one line on stderr and exit code 2. Anything unexpected also ends
in one line and exit code 2 (set ``NMRF_DEBUG=1`` to see the traceback): a user must never get a
traceback, and a verification that failed in any way has not verified anything. The line is
printable whatever the input held (a newline or an escape sequence in a path is shown escaped,
a path of thousands of characters shortened), and with ``--json`` the same failure is also one
JSON object on stdout, ``{"error": ..., "exit_code": 2, "command": ...}``, so a CI job that
parses stdout always gets an object.

Signals: SIGTERM and SIGINT end the run like an error (exit 143 and 130, one line, also under
``--quiet``): the exception unwinds through every ``atomic_outputs``/``atomic_directory`` block
(their temporaries are removed; a commit in progress finishes first, signals are held back during
it) and ``release_outputs`` removes the lock files.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import warnings
from typing import Annotated

import typer

from nmrf import __version__
from nmrf.errors import InputError, VerificationError

from .conform_check import conform_check
from .explain import explain
from .identify import identify
from .ingest import ingest
from .iso import iso
from .occupancy import occupancy
from .options import release_outputs
from .output import with_output
from .reach import reach
from .simulate import simulate
from .verify_trajectory import verify_trajectory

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
def _root(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print the version and exit.")] = False) -> None:
    _blas_on_one_thread()


def _blas_on_one_thread() -> None:
    """Every matrix nmrf multiplies is small (state dimension ≤ 8, a few hundred rows at most), where a
    multi-threaded BLAS only spins its threads: on a 2-core machine that cost a third of the test suite's
    CPU time and two thirds of identify's. A command therefore keeps BLAS on one thread, and the
    environment says so to the worker processes it starts (the closed loop's Dask cluster), unless the
    user set a thread count."""
    from threadpoolctl import threadpool_limits
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    threads = os.environ["OPENBLAS_NUM_THREADS"]
    threadpool_limits(limits=int(threads) if threads.isdigit() and int(threads) > 0 else 1, user_api="blas")


# with_output gives every command --quiet and --json (nmrf.cli.output)
app.command("reach")(with_output(reach))
app.command("simulate")(with_output(simulate))
app.command("ingest")(with_output(ingest))
app.command("identify")(with_output(identify))
app.command("conform-check")(with_output(conform_check))
app.command("verify-trajectory")(with_output(verify_trajectory))
app.command("explain")(with_output(explain))
app.command("occupancy")(occupancy)        # has its own --json contract (a JSON list of capsules)
app.command("iso")(with_output(iso))

USAGE = "usage: nmrf [--version] COMMAND [ARGS]... (see 'nmrf --help')"


class Terminated(BaseException):
    """SIGTERM arrived (a BaseException, like KeyboardInterrupt: no ``except Exception`` stops it)."""


class Interrupted(BaseException):
    """SIGINT arrived. Not KeyboardInterrupt: typer turns that into a silent exit 130."""


#: exit codes of the signals that end a run: 128 + the signal number, as a shell reports them
SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143}
MAX_SHOWN = 300        # characters of one path or value shown in an error line


def _printable(text: str) -> str:
    """``text`` on one printable line: control characters escaped, long runs of text shortened."""
    out = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)
    words = out.split(" ")
    words = [w if len(w) <= MAX_SHOWN else f"{w[:MAX_SHOWN // 2]}…[{len(w)} characters]…{w[-60:]}" for w in words]
    return " ".join(words)


_JSON: dict = {"wanted": False, "command": None}


def _wants_json(argv: list[str]) -> tuple[bool, str | None]:
    """Whether ``--json`` was asked for (before any ``--``), and the command name."""
    head = argv[: argv.index("--")] if "--" in argv else argv
    command = next((a for a in head if not a.startswith("-")), None)
    return "--json" in head, command


def _fail(message: str, code: int = 2, prefix: str = "nmrf: error: ") -> None:
    line = _printable(message)
    print(f"{prefix}{line}", file=sys.stderr)
    if _JSON["wanted"]:
        try:
            print(json.dumps({"error": line, "exit_code": code, "command": _JSON["command"]}), flush=True)
        except (OSError, ValueError):
            _silence_stdout()
    sys.exit(code)


def _on_sigterm(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)       # a second one must not cut the clean-up short
    raise Terminated()


def _on_sigint(signum, frame) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise Interrupted()


def _install_signals() -> dict:
    """Our handlers; returns the earlier ones (restored when ``main`` returns: in-process callers)."""
    old = {}
    try:
        for sig, handler in ((signal.SIGTERM, _on_sigterm), (signal.SIGINT, _on_sigint)):
            old[sig] = signal.signal(sig, handler)
    except ValueError:         # pragma: no cover - not the main thread (embedded use)
        pass
    return old


def _os_error(exc: OSError) -> str:
    name = exc.filename if exc.filename is not None else None
    reason = exc.strerror or type(exc).__name__
    return f"{name}: {reason}" if name is not None else reason


def _usage_message(exc: Exception) -> str:
    """Click's message for a refused value, saying what was given.

    Typer checks values with pydantic (the validation error is the cause of click's exception):
    its messages name the rule ("Input should be less than or equal to 1") but not the value, and
    prefix choice errors with "Value error, "."""
    fmt = getattr(exc, "format_message", None)
    message = fmt() if callable(fmt) else str(exc)
    message = message.replace(": Value error, ", ": ")
    errors = getattr(exc.__cause__, "errors", None)
    try:
        given = errors()[0].get("input") if callable(errors) else None
    except (IndexError, AttributeError, TypeError):
        given = None
    if isinstance(given, str) and repr(given) not in message:
        message = f"{message.rstrip('.')}, got {given}"
    return message


def _std_stream(exc: OSError) -> str | None:
    """'stdout' if ``exc`` came from printing (``nmrf.cli.output``; stdout on ``/dev/full``), else None."""
    if exc.filename is not None:
        return None
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.endswith(os.path.join("cli", "output.py")):
            return "stdout"
        tb = tb.tb_next
    return None


def _ignore_signals() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except ValueError:      # pragma: no cover - not the main thread
            pass


def _silence_stdout() -> None:
    """After a broken pipe, point stdout at /dev/null so the interpreter's final flush is quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # pragma: no cover - stdout without a descriptor (tests)
        pass


def main(argv: list[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    _JSON["wanted"], _JSON["command"] = _wants_json(args)
    old = _install_signals()
    try:
        _main(args)
    finally:
        release_outputs()
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _main(argv: list[str] | None) -> None:
    try:
        with warnings.catch_warnings():
            # a floating-point overflow means a result built on inf: fail with the reason instead of
            # printing a RuntimeWarning above an exit code 0 (the inputs that cause it are refused
            # up front by nmrf.limits; this catches what slips through)
            warnings.filterwarnings("error", message=r"overflow encountered", category=RuntimeWarning)
            rv = app(args=argv, prog_name="nmrf", standalone_mode=False)
    except InputError as exc:   # library errors name a setting; here it becomes the flag
        _fail(exc.render_with(lambda o: "--" + o.replace("_", "-")))
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt, Interrupted):
        _ignore_signals()
        _fail("interrupted (SIGINT); temporaries and locks removed, earlier outputs unchanged or complete",
              SIGNAL_EXIT["SIGINT"])
    except Terminated:
        _ignore_signals()
        _fail("terminated (SIGTERM); temporaries and locks removed, earlier outputs unchanged or complete",
              SIGNAL_EXIT["SIGTERM"])
    except BrokenPipeError:
        _silence_stdout()
        sys.exit(1)
    except typer.TyperException as exc:  # click's usage errors (typer >= 0.25 vendors click)
        if type(exc).__name__ == "NoArgsIsHelpError":   # bare `nmrf`: one usage line
            print(USAGE, file=sys.stderr)
            sys.exit(2)
        message = _usage_message(exc)
        ctx = getattr(exc, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        _fail(" ".join(message.split()) + hint)
    except VerificationError as exc:
        _fail(f"numerical failure: {' '.join(str(exc).split())}; nothing was verified")
    except (OverflowError, FloatingPointError, RuntimeWarning) as exc:
        _fail(f"numerical overflow ({' '.join(str(exc).split())}): an input is too large; nothing was verified")
    except MemoryError:
        _fail("out of memory: the problem is too large for this machine (reduce the horizon or the "
              "number of steps)")
    except OSError as exc:     # the system refused a read or write: a full disk, a name too long
        stream = _std_stream(exc)
        if stream is not None:
            _silence_stdout()
            _fail(f"cannot write to {stream} ({exc.strerror or type(exc).__name__})")
        _fail(f"{_os_error(exc)}; nothing was verified or written")
    except Exception as exc:
        if os.environ.get("NMRF_DEBUG"):
            raise
        text = " ".join(str(exc).split()) or "no message"
        _fail(f"internal error ({type(exc).__name__}: {text}); nothing was verified. "
              "Set NMRF_DEBUG=1 for the traceback and please report it")
    try:
        sys.stdout.flush()
    except OSError as exc:
        _silence_stdout()
        _JSON["wanted"] = False
        _fail(f"cannot write to stdout ({exc.strerror or type(exc).__name__})")
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    main()
