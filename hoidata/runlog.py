"""The training log of a run, ``RUN/log.jsonl``: one JSON object per line (``hoi train`` writes it,
``hoi train --resume`` cuts it back to its checkpoint, ``hoi plot RUN`` draws it)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from .errors import InputError


def read_run_log(path: str | os.PathLike) -> list[tuple[int, dict, str]]:
    """``(line number, record, line text)`` of every line of a run log, in order.

    A torn last line (no newline after it: the run was killed while writing it) is left
    out. Any other line that is not a JSON object is an :class:`InputError` naming the file
    and the line: the log is damaged, and nothing should be read past it (or cut from it)
    as if it were fine.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, None, "no training log (is this a run directory of hoi train?)") from None
    except OSError as err:
        raise InputError(path, None, f"cannot read: {err.strerror or err}") from None
    lines = data.split(b"\n")
    torn = len(lines) - 1 if lines[-1].strip() else None  # the last line has no newline after it
    out = []
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
            why = None if isinstance(rec, dict) else f"a JSON {type(rec).__name__}, not an object"
        except UnicodeDecodeError:
            why = "not UTF-8 text"
        except json.JSONDecodeError as err:
            why = f"not JSON ({err.msg} at column {err.colno})"
        if why is not None:
            if i == torn:
                continue
            raise InputError(path, f"line {i + 1}", f"{why}: the log is damaged (repair or delete that line)")
        step = rec.get("step", 0)
        if isinstance(step, bool) or not isinstance(step, (int, float)) or step != step:
            raise InputError(path, f"line {i + 1}", f"step {str(step)[:40]!r} is not a number: the log is damaged "
                                                    "(repair or delete that line)")
        out.append((i + 1, rec, raw.decode("utf-8").strip()))
    return out
