"""Progress reporting shared by the pipelines: a rich bar on a terminal, quiet otherwise.

Whether bars are drawn is one process-wide setting, :func:`set_progress` (``True``, ``False``,
or ``None``: a bar when stderr is a terminal), or :func:`progress_enabled` for a block; every
:func:`progress_bar` without an explicit ``enabled`` reads it. Dask worker processes keep the
default and draw no bars: the bars are opened by the client only.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

_enabled: bool | None = None


def set_progress(enabled: bool | None) -> None:
    """Draw progress bars (``True``), never (``False``), or when stderr is a terminal (``None``)."""
    global _enabled
    _enabled = enabled


@contextmanager
def progress_enabled(flag: bool | None) -> Iterator[None]:
    """:func:`set_progress` ``(flag)`` for the block, then the setting it replaced."""
    before = _enabled
    set_progress(flag)
    try:
        yield
    finally:
        set_progress(before)


@contextmanager
def progress_bar(description: str, total: int, unit: str = "items", enabled: bool | None = None,
                 rate_label: str | None = None) -> Iterator[Callable[..., None]]:
    """Yield ``advance(n=1, frames=0, total=None)``; shows a rich bar with a rate on stderr.

    ``rate_label`` (e.g. ``"frames"``) adds a counter of that many units per second,
    fed by the ``frames`` argument of ``advance``. ``enabled`` None: the :func:`set_progress`
    setting.
    """
    if enabled is None:
        enabled = _enabled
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
