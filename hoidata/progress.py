"""Progress reporting shared by the pipelines: a rich bar on a terminal, quiet otherwise."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

@contextmanager
def progress_bar(description: str, total: int, unit: str = "items", enabled: bool | None = None,
                 rate_label: str | None = None) -> Iterator[Callable[..., None]]:
    """Yield ``advance(n=1, frames=0, total=None)``; shows a rich bar with a rate on stderr.

    ``rate_label`` (e.g. ``"frames"``) adds a counter of that many units per second,
    fed by the ``frames`` argument of ``advance``.
    """
    if enabled is None:
        enabled = sys.stderr.isatty()
    start = time.perf_counter()
    state = {"frames": 0}
    if not enabled:
        def advance(n: int = 1, frames: int = 0, total: int | None = None) -> None:
            state["frames"] += frames
        yield advance
        return

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn(unit), TimeElapsedColumn(), TimeRemainingColumn()]
    if rate_label:
        columns.append(TextColumn("{task.fields[rate]}"))
    with Progress(*columns, console=Console(stderr=True), transient=False) as prog:
        task = prog.add_task(description, total=total, rate="")

        def advance(n: int = 1, frames: int = 0, total: int | None = None) -> None:
            state["frames"] += frames
            elapsed = max(time.perf_counter() - start, 1e-9)
            rate = f"{state['frames'] / elapsed:,.0f} {rate_label}/s" if rate_label else ""
            prog.update(task, advance=n, rate=rate, **({"total": total} if total else {}))

        yield advance
