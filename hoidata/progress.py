"""Progress reporting shared by the pipelines: a rich bar on a terminal, quiet otherwise, and
the pipelines' sentences.

Whether bars are drawn is one process-wide setting, :func:`set_progress` (``True``, ``False``,
or ``None``: a bar when stderr is a terminal), or :func:`progress_enabled` for a block; every
:func:`progress_bar` without an explicit ``enabled`` reads it. Dask worker processes keep the
default and draw no bars: the bars are opened by the client only.

The sentences of the pipelines, of ``hstnet.train`` and of the source plans (what they found,
resumed or skipped) go to one logger, :data:`logger` (``logging.getLogger("hoi")``): INFO for
progress, WARNING for a warning. With no logging configured, Python prints the warnings on
stderr and drops the rest; the commands show them with :func:`log_lines`.
"""

from __future__ import annotations

import logging
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

logger = logging.getLogger("hoi")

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


class _Lines(logging.Handler):
    """Each record's bare message as one line on ``sys.<stream>``, looked up at each line (rich's
    bar replaces ``sys.stderr`` while it runs, so a line prints above the bar)."""

    def __init__(self, stream: str):
        super().__init__()
        self.stream = stream

    def emit(self, record: logging.LogRecord) -> None:
        out = getattr(sys, self.stream)
        out.write(record.getMessage() + "\n")
        out.flush()


@contextmanager
def log_lines(stream: str | None = "stderr") -> Iterator[None]:
    """For the block, :data:`logger`'s INFO and above as bare lines on ``sys.<stream>``
    (``"stderr"`` or ``"stdout"``) and nowhere else; ``None``: nowhere (warnings included).
    The handlers, level and propagation it replaced come back at the end."""
    saved = logger.handlers[:], logger.level, logger.propagate
    logger.handlers = [_Lines(stream) if stream else logging.NullHandler()]
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        yield
    finally:
        logger.handlers, level, logger.propagate = saved
        logger.setLevel(level)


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
