"""What every command prints, and where: one home for ``--quiet``, ``--json`` and progress.

Why one module: the commands are read by people at a terminal and by CI jobs and notebooks through
pipes, and both must get the same facts. So every command

* prints its detail (tables, notes) for people on stdout, never wrapped at 80 columns when stdout
  is a pipe or a file (a sentence cut mid-way breaks ``grep``);
* ends with its summary line(s) on stdout — with ``--quiet`` that is all it prints;
* with ``--json`` prints instead exactly one JSON object on stdout holding what the summary line
  says, SI units in the key names (``f_tra_N``, ``horizon_s``); NaN and infinity become ``null``;
* shows progress of long work on stderr, only when stderr is a terminal and not with ``--quiet``,
  so logs and pipes stay clean.

Errors never go through here: they stay one line on stderr (see ``nmrf.cli.main``).

A command gets ``--quiet``/``--json`` by being registered through :func:`with_output` and reaches
its settings with :func:`current`; it does not declare the two options itself.
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Annotated, Any

import typer

QUIET_HELP = "Print only the summary line(s); no tables, no progress."
JSON_HELP = "Print the summary as one JSON object on stdout (units in the key names) instead of text."


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def jsonable(value: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays become numbers and lists, NaN/inf become None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):   # numpy scalar or array
        return jsonable(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return str(value)                                                      # paths


@dataclass(frozen=True)
class Output:
    """The output settings of one command run."""

    quiet: bool = False
    json: bool = False

    def console(self, stderr: bool = False):
        """A rich console on stdout (or stderr) that does not wrap or pad when it is not a terminal."""
        from rich.console import Console
        stream = sys.stderr if stderr else sys.stdout
        tty = _is_tty(stream)
        return Console(file=stream, highlight=False, soft_wrap=not tty, width=None if tty else 250,
                       emoji=False, markup=False)

    def say(self, *items: Any) -> None:
        """Detail for people (tables, notes): not with --quiet or --json."""
        if self.quiet or self.json:
            return
        con = self.console()
        for item in items:
            con.print(item)

    def line(self, text: str) -> None:
        """A summary line: printed unless --json (whose object carries the same facts)."""
        if not self.json:
            print(text, file=sys.stdout, flush=True)

    def result(self, data: dict) -> None:
        """The machine-readable summary: one JSON object on stdout, only with --json."""
        if self.json:
            print(json.dumps(jsonable(data), allow_nan=False), file=sys.stdout, flush=True)

    @property
    def shows_progress(self) -> bool:
        return not self.quiet and _is_tty(sys.stderr)

    @contextmanager
    def progress(self, description: str, total: float | None = None,
                 unit: str = "") -> Iterator[Callable[..., None]]:
        """Yield ``update(completed, total=None, description=None)`` driving a bar on stderr.

        ``unit`` follows the count (``"cases"``, ``"cycles"``). Off (a no-op ``update``) when stderr
        is not a terminal or with --quiet.
        """
        if not self.shows_progress:
            yield lambda *a, **k: None
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        count = "{task.completed:.0f}" + ("/{task.total:.0f}" if total is not None else "") + (f" {unit}" if unit else "")
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn(count), TimeElapsedColumn(),
                      console=self.console(stderr=True), transient=True) as bar:
            task = bar.add_task(description, total=total)

            def update(completed: float, total: float | None = None, description: str | None = None) -> None:
                kw: dict[str, Any] = {"completed": completed}
                if total is not None:
                    kw["total"] = total
                if description is not None:
                    kw["description"] = description
                bar.update(task, **kw)
            yield update


_current: ContextVar[Output | None] = ContextVar("nmrf_output", default=None)


def current() -> Output:
    """The output settings of the running command (defaults when called outside a command)."""
    return _current.get() or Output()


def with_output(fn: Callable) -> Callable:
    """Give a command ``--quiet`` and ``--json`` without it declaring them.

    The wrapper's signature is the command's plus the two options, so typer lists them in
    ``--help``; while the command runs, :func:`current` returns the chosen settings.
    """
    sig = inspect.signature(fn, eval_str=True)      # typer reads the Annotated metadata off it
    extra = [
        inspect.Parameter("quiet", inspect.Parameter.KEYWORD_ONLY, default=False,
                          annotation=Annotated[bool, typer.Option("--quiet", "-q", help=QUIET_HELP)]),
        inspect.Parameter("json_output", inspect.Parameter.KEYWORD_ONLY, default=False,
                          annotation=Annotated[bool, typer.Option("--json", help=JSON_HELP)]),
    ]

    @functools.wraps(fn)
    def command(*args: Any, quiet: bool = False, json_output: bool = False, **kwargs: Any) -> Any:
        token = _current.set(Output(quiet=quiet, json=json_output))
        try:
            return fn(*args, **kwargs)
        finally:
            _current.reset(token)

    command.__signature__ = sig.replace(parameters=[*sig.parameters.values(), *extra])  # type: ignore[attr-defined]
    command.__annotations__ = {**{p.name: p.annotation for p in sig.parameters.values()},
                               **{p.name: p.annotation for p in extra}, "return": sig.return_annotation}
    return command
