"""Progress for long work on the command line: a rich bar (or spinner) on stderr, so stdout stays the
command's result. The bar is transient: where stderr is not a terminal (a log, CI) nothing is drawn,
and the command's own closing line says what was done."""
from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def bar(description: str, total: int | None) -> Iterator[Callable[..., None]]:
    """Yields `advance(n=1, description=None)`; `total` None (a stream) shows a spinner and a count."""
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    columns = [SpinnerColumn(), TextColumn("{task.description}")]
    if total:
        columns += [BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()]
    else:
        columns += [TextColumn("{task.completed:.0f}")]
    columns.append(TimeElapsedColumn())
    with Progress(*columns, console=Console(file=sys.stderr), transient=True) as p:
        task = p.add_task(description, total=total or None)

        def advance(n: float = 1, description: str | None = None) -> None:
            p.update(task, advance=n, **({"description": description} if description else {}))

        yield advance
