"""A small JSON ledger beside a store that a resumed run trusts.

``STORE.zarr`` has its ledgers at ``STORE.zarr.hoi-ledger*.json`` (beside it, not in
it, so Zarr never meets an unknown file). Written atomically (temp file ``LEDGER.tmp-<pid>`` + rename) after each step, so a kill
at any moment leaves either the old or the new ledger, and at worst a temp file of a
write that never happened. The next writer of the ledger (the only writer of its store)
removes such temp files, and so does removing the ledger when the command completes: a
resumed or overwritten run leaves nothing of a killed one behind.
"""

from __future__ import annotations

import glob
import json
import os
import re
from typing import Any

import fsspec

LEDGER_NAME = "hoi-ledger.json"


def _is_local(path: str) -> bool:
    return "://" not in path or path.startswith("file://")


def ledger_path(store: str | os.PathLike, name: str = LEDGER_NAME) -> str:
    s = os.fspath(store).rstrip("/")
    return f"{s}.{name.lstrip('.')}"


def read_ledger(store: str | os.PathLike, name: str = LEDGER_NAME) -> dict[str, Any] | None:
    """The ledger dict, or None when there is none (or it is unreadable)."""
    p = ledger_path(store, name)
    try:
        with fsspec.open(p, "r") as fh:
            return json.load(fh)
    except (FileNotFoundError, ValueError):
        return None


def _local(path: str) -> str:
    return path[len("file://"):] if path.startswith("file://") else path


def _remove_temps(ledger: str, keep: str | None = None) -> None:
    """Delete the temp files of killed writes of one (local) ledger, except ``keep``."""
    for tmp in glob.glob(glob.escape(ledger) + ".tmp-*"):
        if tmp != keep:
            try:
                os.remove(tmp)
            except FileNotFoundError:  # pragma: no cover - removed meanwhile
                pass


def write_ledger(store: str | os.PathLike, data: dict[str, Any], name: str = LEDGER_NAME) -> None:
    """Atomically replace the ledger with ``data`` (and drop temp files that killed writes left)."""
    p = ledger_path(store, name)
    text = json.dumps(data, sort_keys=True)
    if _is_local(p):
        local = _local(p)
        tmp = f"{local}.tmp-{os.getpid()}"
        _remove_temps(local, keep=tmp)
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, local)
    else:  # object stores replace whole objects on put
        with fsspec.open(p, "w") as fh:
            fh.write(text)


def remove_ledger(store: str | os.PathLike, name: str = LEDGER_NAME) -> None:
    """Remove a ledger and the temp files of its killed writes."""
    p = ledger_path(store, name)
    if _is_local(p):
        _remove_temps(_local(p))
    fs, _, paths = fsspec.get_fs_token_paths(p)
    if fs.exists(paths[0]):
        fs.rm(paths[0])


def remove_all_ledgers(store: str | os.PathLike) -> None:
    """Remove every ledger of a store, with their temp files (when the store itself is replaced)."""
    s = os.fspath(store).rstrip("/")
    fs, _, paths = fsspec.get_fs_token_paths(s)
    for p in fs.glob(paths[0] + ".hoi-ledger*.json") + fs.glob(paths[0] + ".hoi-ledger*.json.tmp-*"):
        fs.rm(p)


#: zarr's LocalStore writes every file as ``NAME.<32 hex>.partial`` and renames it into place;
#: a process killed mid-write leaves that temp file behind.
_PARTIAL = re.compile(r"\.[0-9a-f]{32}\.partial$")


def remove_partial_writes(store: str | os.PathLike) -> int:
    """Delete the temp files of writes that a killed writer left in a local store; returns how many.

    Called by a resuming writer (the only writer of the store), before it writes.
    Object stores write whole objects, so there is nothing to clean there.
    """
    s = os.fspath(store)
    if not _is_local(s):
        return 0
    s = _local(s)
    n = 0
    for dirpath, _, files in os.walk(s):
        for f in files:
            if _PARTIAL.search(f):
                try:
                    os.remove(os.path.join(dirpath, f))
                    n += 1
                except FileNotFoundError:  # pragma: no cover
                    pass
    return n
