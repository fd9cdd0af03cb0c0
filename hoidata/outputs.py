"""What a command may replace: only what it can prove is its own output, and only with
``--overwrite``: a command never loses a user's data.

Every command that creates a path the user names checks it here before it writes:

* :func:`check_store_out` - ``hoi prepare grab|ho3d --out STORE``: a hoi store (a folder whose
  ``zarr.json`` holds root attrs ``hoi`` with a ``schema``);
* :func:`check_run_out` / :func:`clear_run` - ``hoi train --out RUN``: a hoi run folder (its
  ``config.json`` is the run record ``hoi train`` writes: ``train`` options and ``model_name``);
* :func:`check_root_out` - ``hoi synth grab|ho3d OUT``: a synthetic root (``hoi-synthetic.json``);
* :func:`check_file_out` - ``hoi show --out`` / ``hoi plot --out``: a rendered file of the same
  format (the user names it explicitly: regenerating it is the normal use).

Refused always, with or without ``--overwrite``: a symbolic link (to anything, or dangling:
hoi never writes through one), a path inside a Zarr store (an ancestor holds ``zarr.json``;
writing there breaks that store for every command), a path under a file, and an existing
file or folder that is not provably hoi's. Each refusal is one line naming the path and the
option; nothing is touched before it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from hoidata.errors import InputError

#: What ``hoi train`` writes in a run folder (and the temp files of its atomic writes).
RUN_FILES = ("config.json", "log.jsonl", "last.pt", "best.pt")
_RUN_DEBRIS = re.compile(r"^(?:(?:last|best)\.pt\.tmp|config\.json\.tmp-\d+)$")
#: zarr's LocalStore temp files (``NAME.<32 hex>.partial``): it writes every file so and renames
#: it into place, so a killed write leaves one (hoi's own chunk writes use the same names).
ZARR_PARTIAL = re.compile(r"\.[0-9a-f]{32}\.partial$")
SYNTHETIC_MARKER = "hoi-synthetic.json"


def is_remote(path: str | os.PathLike) -> bool:
    p = os.fspath(path)
    return "://" in p and not p.startswith("file://")


def local_path(path: str | os.PathLike) -> str:
    p = os.fspath(path)
    return p[len("file://"):] if p.startswith("file://") else p


def _refuse(path, option: str, message: str):
    raise InputError(path, option, message)


def hoi_store_state(path: str | os.PathLike) -> str:
    """``"hoi"`` when the folder ``path`` is a hoi store (its ``zarr.json`` is a group with
    root attrs ``hoi.schema``), ``"zarr"`` for another Zarr node, ``"unreadable"`` for a
    ``zarr.json`` that does not parse, ``"none"`` without one."""
    meta = os.path.join(os.fspath(path), "zarr.json")
    if not os.path.isfile(meta):
        return "none"
    try:
        with open(meta, "rb") as fh:
            doc = json.loads(fh.read())
    except (OSError, ValueError):
        return "unreadable"
    hoi = doc.get("attributes", {}).get("hoi") if isinstance(doc, dict) else None
    if isinstance(doc, dict) and doc.get("node_type") == "group" and isinstance(hoi, dict) and "schema" in hoi:
        return "hoi"
    return "zarr"


def _check_place(path: str, option: str) -> None:
    """The refusals every output shares: a link, a path inside a Zarr store or under a file."""
    if os.path.islink(path):
        _refuse(path, option, f"a symbolic link (to {os.readlink(path)}); hoi never writes through a link, "
                              f"even with --overwrite: name the real path or another {option}")
    parent = os.path.dirname(os.path.abspath(path))
    while True:
        if os.path.exists(parent) and not os.path.isdir(parent):
            _refuse(path, option, f"{parent} is a file, not a folder")
        if os.path.isfile(os.path.join(parent, "zarr.json")):
            _refuse(path, option, f"inside the store {parent}; writing there would break that store: "
                                  f"choose a path outside it")
        up = os.path.dirname(parent)
        if up == parent:
            return
        parent = up


def check_store_out(out: str | os.PathLike, *, option: str = "--out") -> str:
    """Where ``hoi prepare`` may build a store: ``"absent"``, ``"empty"`` (an empty folder) or
    ``"store"`` (a hoi store: the caller still decides on --resume / --overwrite);
    ``"remote"`` for an fsspec URL (checked through Zarr by the caller). Anything else is
    refused, whatever the flags."""
    if is_remote(out):
        return "remote"
    p = local_path(out).rstrip("/") or "/"
    _check_place(p, option)
    if not os.path.exists(p):
        return "absent"
    if not os.path.isdir(p):
        _refuse(p, option, "an existing file, not a hoi store; hoi replaces only its own stores, even with "
                           f"--overwrite: move it away or choose another {option}")
    state = hoi_store_state(p)
    if state == "hoi":
        return "store"
    if state == "zarr":
        _refuse(p, option, "a Zarr store without root attrs 'hoi' (not a hoi store); hoi replaces only its own "
                           f"stores, even with --overwrite: choose another {option}")
    if state == "unreadable":
        _refuse(p, option, "zarr.json does not parse: not provably a hoi store, so hoi does not replace it, even "
                           f"with --overwrite: remove it yourself or choose another {option}")
    if os.listdir(p):
        _refuse(p, option, "exists and is not a hoi store (a folder without zarr.json); refusing to write into it "
                           f"or replace it, even with --overwrite: choose an empty or new {option}")
    return "empty"


def remove_store_folder(path: str, ignore_errors: bool = False) -> None:
    """Delete the local store folder ``path``, its root ``zarr.json`` last: a deletion killed
    half way leaves a folder that is still provably a hoi store (its root attrs), which a later
    run may remove (:func:`remove_store_debris`) or replace, instead of anonymous debris
    nothing may touch."""
    root_meta = os.path.join(path, "zarr.json")
    try:
        entries = os.listdir(path)
    except OSError:
        if not ignore_errors:
            raise
        return
    for entry in entries:
        full = os.path.join(path, entry)
        if full == root_meta:
            continue
        if os.path.isdir(full) and not os.path.islink(full):
            shutil.rmtree(full, ignore_errors=ignore_errors)
        else:
            try:
                os.remove(full)
            except OSError:
                if not ignore_errors:
                    raise
    shutil.rmtree(path, ignore_errors=ignore_errors)


def remove_store_debris(base: str) -> None:
    """Remove what a killed replacement of the store ``base`` left beside it (``BASE.hoi-tmp-XXXXXXXX``
    and ``...-old``), but only folders that are provably hoi's: a hoi store, or one holding nothing
    but zarr's temp files (killed while its first ``zarr.json`` was written). Anything else with
    such a name (a link, a file, a foreign folder) is left alone."""
    parent, name = os.path.split(base)
    parent = parent or "."
    pattern = re.compile(re.escape(name) + r"\.hoi-tmp-[0-9a-f]{8}(?:-old)?$")
    try:
        entries = os.listdir(parent)
    except OSError:
        return
    for entry in entries:
        if not pattern.fullmatch(entry):
            continue
        path = os.path.join(parent, entry)
        if os.path.islink(path) or not os.path.isdir(path):
            continue
        if hoi_store_state(path) == "hoi" or all(ZARR_PARTIAL.search(e) for e in os.listdir(path)):
            remove_store_folder(path, ignore_errors=True)


def is_run_config(path: str | os.PathLike) -> bool:
    """True when ``path`` is the ``config.json`` that ``hoi train`` writes (every version: a JSON
    object with ``train`` options naming the store and view, and ``model_name``)."""
    try:
        with open(path, "rb") as fh:
            doc = json.loads(fh.read())
    except (OSError, ValueError):
        return False
    train = doc.get("train") if isinstance(doc, dict) else None
    return isinstance(train, dict) and "store" in train and "view" in train and "model_name" in doc


def _run_entries(out: str) -> tuple[list[str], list[str]]:
    """(hoi's entries, the others) of an existing run folder."""
    ours, other = [], []
    for e in sorted(os.listdir(out)):
        full = os.path.join(out, e)
        mine = (e in RUN_FILES or _RUN_DEBRIS.match(e)) and os.path.isfile(full) and not os.path.islink(full)
        (ours if mine else other).append(e)
    return ours, other


def check_run_out(out: str | os.PathLike, *, resume: bool, overwrite: bool, option: str = "--out") -> str:
    """Where ``hoi train`` may write a run: ``"absent"``, ``"empty"`` (a folder with nothing, or only
    the temp files of a run killed while it started) or ``"run"`` (a previous hoi run, continued with
    --resume or replaced with --overwrite). Refused: a link, a file, a store, a folder holding
    files hoi did not write (a ``config.json`` that is not a hoi run record included), and an
    existing run without --resume or --overwrite."""
    p = os.fspath(out).rstrip("/") or "/"
    _check_place(p, option)
    if not os.path.exists(p):
        return "absent"
    if not os.path.isdir(p):
        _refuse(p, option, f"an existing file, not a run folder; refusing to replace it, even with --overwrite: "
                           f"choose another {option}")
    if hoi_store_state(p) != "none":
        _refuse(p, option, f"a Zarr store, not a run folder; refusing to write into it: choose another {option}")
    ours, other = _run_entries(p)
    config = os.path.join(p, "config.json")
    if "config.json" in ours and not is_run_config(config):
        _refuse(p, option, "config.json is not a hoi run record (no 'train' options and 'model_name'); refusing "
                           f"to write into a folder hoi did not make, even with --overwrite: choose another {option}")
    if not ours and not other:
        return "empty"
    if "config.json" not in ours:
        if other or any(e in RUN_FILES for e in ours):  # files, but no run record of hoi's
            names = ", ".join((other + ours)[:3]) + (", ..." if len(other + ours) > 3 else "")
            _refuse(p, option, f"a folder with no hoi run record (config.json) but other files ({names}); refusing "
                               f"to write into it, even with --overwrite: choose an empty or new {option}")
        return "empty"  # only the temp files of a start that was killed
    if not resume and not overwrite:
        _refuse(p, option, "a run already exists here; use --resume to continue it, --overwrite to replace it, "
                           f"or another {option}")
    return "run"


def clear_run(out: str | os.PathLike) -> list[str]:
    """Remove the files a previous hoi run wrote in ``out`` (:data:`RUN_FILES` and temp files), the
    run record last, so a kill meanwhile leaves a folder that is still recognised as a run. Other
    files (a plot the user saved there) are kept; returns their names."""
    p = os.fspath(out)
    if not os.path.isdir(p) or not is_run_config(os.path.join(p, "config.json")):
        return []
    ours, other = _run_entries(p)
    for e in sorted(ours, key=lambda e: e == "config.json"):
        os.unlink(os.path.join(p, e))
    return other


def write_record(folder: str | os.PathLike, name: str, text: str) -> None:
    """Write ``folder/name`` atomically (temp file ``name.tmp-<pid>`` + rename): a kill leaves the
    old record or the new one, never a torn one that a later ``--resume`` or ``--overwrite``
    could not recognise as hoi's. Temp files of earlier, killed writes of ``name`` are removed."""
    folder = os.fspath(folder)
    path = os.path.join(folder, name)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    debris = re.compile(rf"^{re.escape(name)}\.tmp-\d+$")
    for e in os.listdir(folder):
        full = os.path.join(folder, e)
        if debris.match(e) and os.path.isfile(full) and not os.path.islink(full):
            try:
                os.unlink(full)
            except OSError:
                pass


def write_run_config(out: str | os.PathLike, text: str) -> None:
    """Write ``RUN/config.json`` with :func:`write_record`."""
    write_record(out, "config.json", text)


def check_root_out(out: str | os.PathLike, *, option: str = "OUT") -> None:
    """``hoi synth``: OUT must be new, empty, or a synthetic root written before (its
    ``hoi-synthetic.json`` marker); files it would write over elsewhere are refused."""
    p = os.fspath(out).rstrip("/") or "/"
    _check_place(p, option)
    if not os.path.exists(p):
        return
    if not os.path.isdir(p):
        _refuse(p, option, f"an existing file, not a folder; refusing to replace it: choose another {option}")
    if hoi_store_state(p) != "none":
        _refuse(p, option, f"a Zarr store, not a source root; refusing to write into it: choose another {option}")
    if os.listdir(p) and not os.path.isfile(os.path.join(p, SYNTHETIC_MARKER)):
        _refuse(p, option, f"a folder that is not a synthetic root of hoi's (no {SYNTHETIC_MARKER}); refusing to "
                           f"write into it: choose an empty or new {option}")


#: File formats hoi renders, by extension: how to recognise a file of that format.
_RENDER_MAGIC = {".png": (b"\x89PNG\r\n\x1a\n",), ".gif": (b"GIF87a", b"GIF89a"), ".html": None}


def _same_format(path: str, ext: str) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    magic = _RENDER_MAGIC.get(ext)
    if magic is None:  # hoi show's page
        return head.lstrip().lower().startswith(b"<!doctype html>") and b"<title>hoi show:" in head
    return head.startswith(magic)


def check_file_out(out: str | os.PathLike, *, overwrite: bool, option: str = "--out") -> None:
    """A rendered file (``hoi show``, ``hoi plot``): never through a link, never over a folder or
    inside a store; an existing file is replaced when it is a file of the same format (a render
    the user regenerates) or with --overwrite."""
    p = os.fspath(out)
    _check_place(p, option)
    parent = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(parent):
        _refuse(p, option, f"its folder {parent} does not exist: make it first or choose another {option}")
    if not os.path.lexists(p):
        return
    if os.path.isdir(p):
        _refuse(p, option, f"a folder; hoi writes a file here, it never replaces a folder: choose another {option}")
    if not os.path.isfile(p):
        _refuse(p, option, f"not a regular file; refusing to replace it: choose another {option}")
    ext = Path(p).suffix.lower()
    if not overwrite and not _same_format(p, ext):
        kind = "a page of hoi show" if ext == ".html" else f"a {ext[1:].upper()} image"
        _refuse(p, option, f"an existing file that is not {kind}; use --overwrite to replace it or choose "
                           f"another {option}")
