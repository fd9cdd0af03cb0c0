"""The resume ledger of a command writing into a store: a small JSON file beside it that a
resumed run trusts (:class:`Ledger`; ``hoi prepare``, ``perturb`` and ``refine`` use it).

``STORE.zarr`` has its ledgers at ``STORE.zarr.hoi-ledger*.json`` (beside it, not in
it, so Zarr never meets an unknown file). A ledger is JSON lines: the run's line
(``{"ledger": 2, "params": ..., "flushed": ...}``), then one line per committed step,
appended and fsynced as the step commits: a step costs the bytes of its own line, where a
rewrite of the whole state at every step would grow with the run (1,334 GRAB files: ~0.9 MB
of JSON per step at the end, ~20 s of encoding in all). A kill mid-append leaves a torn
last line, which is not a step (the next commit rewrites the file without it). Whole
rewrites (the first line, a resumed run's first commit, object stores, which cannot
append) are atomic: temp file ``LEDGER.tmp-<pid>`` + rename, so a kill leaves the old or
the new ledger, and at worst a temp file of a write that never happened. The next writer
of the ledger (the only writer of its store) removes such temp files, and so does
removing the ledger when the command completes: a resumed or overwritten run leaves
nothing of a killed one behind (and :func:`remove_partial_writes` removes the temp files
of zarr's killed writes in the store). A ledger holding the whole state in one JSON
object (the form earlier hoi versions write) is read as well. Tests make a run crash
between two steps with :func:`inject_failure`.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
from typing import Any, Iterable, Iterator

import fsspec

from hoidata.errors import StoreError
from hoidata.outputs import ZARR_PARTIAL

LEDGER_NAME = "hoi-ledger.json"


def _is_local(path: str) -> bool:
    return "://" not in path or path.startswith("file://")


def ledger_path(store: str | os.PathLike, name: str = LEDGER_NAME) -> str:
    s = os.fspath(store).rstrip("/")
    return f"{s}.{name.lstrip('.')}"


#: The first line of a ledger of JSON lines names its form.
_FORM = 2


def _parse_ledger(text: str) -> dict[str, Any] | None:
    """A ledger file's text -> its state, or None when it holds none (a torn last line is no
    step). The state: ``params``, ``done``, ``needs``, ``flushed``, ``records`` (:class:`Ledger`)."""
    lines = text.split("\n")
    try:
        head = json.loads(lines[0])
    except ValueError:
        head = None
    if not (isinstance(head, dict) and head.get("ledger") == _FORM):
        try:  # the one-object form: the whole state at once
            state = json.loads(text)
        except ValueError:
            return None
        return state if isinstance(state, dict) else None
    state = {"params": head.get("params"), "done": 0, "needs": [], "flushed": dict(head.get("flushed") or {}),
             "records": []}
    for line in lines[1:]:
        if not line:
            continue
        try:
            step = json.loads(line)
            records, needs, flushed = step["records"], step["needs"], step["flushed"]
        except (ValueError, TypeError, KeyError):  # torn by a kill mid-append: the last line
            break
        state["records"].extend(records)
        state["needs"].append(needs)
        state["flushed"].update(flushed)
        state["done"] += 1
    return state


def read_ledger(store: str | os.PathLike, name: str = LEDGER_NAME) -> dict[str, Any] | None:
    """The ledger's state dict, or None when there is none (or it is unreadable)."""
    p = ledger_path(store, name)
    try:
        with fsspec.open(p, "r") as fh:
            return _parse_ledger(fh.read())
    except (FileNotFoundError, UnicodeDecodeError):
        return None


def _ledger_lines(state: dict[str, Any]) -> str:
    """The JSON lines of a whole ledger ``state``: the run's line, then a line per step."""
    by_step: dict[int, list] = {}
    for r in state["records"]:
        by_step.setdefault(r["step"], []).append(r)
    out = [json.dumps({"ledger": _FORM, "params": state["params"], "flushed": state["flushed"]}, sort_keys=True)]
    out += [_step_line(by_step.get(i, []), need, {}) for i, need in enumerate(state["needs"])]
    return "\n".join(out) + "\n"


def _step_line(records: list, needs: dict, flushed: dict) -> str:
    return json.dumps({"records": records, "needs": needs, "flushed": flushed}, sort_keys=True)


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
    """Atomically replace the ledger with the state ``data`` (and drop temp files that killed writes left)."""
    p = ledger_path(store, name)
    text = _ledger_lines(data)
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


#: Tests: a run raises ``RuntimeError("injected failure (test)")`` right after committing
#: this many steps (a crash between two writes); None otherwise. Set with :func:`inject_failure`.
_fail_after: int | None = None


@contextlib.contextmanager
def inject_failure(after: int) -> Iterator[None]:
    """Within the block, every :class:`Ledger` raises after ``after`` commits of its run (tests)."""
    global _fail_after
    old, _fail_after = _fail_after, int(after)
    try:
        yield
    finally:
        _fail_after = old


_STATE_KEYS = {"params", "done", "needs", "flushed", "records"}


class Ledger:
    """The resume state of one command writing into one store, in ``STORE.<name>`` beside it.

    The command's work is a sequence of steps (a source file, a block of frames, a clip)
    committed in order. The state (JSON)::

        params   what a resumed run must have been started with (the command's options)
        done     steps committed
        needs    per committed step, {writer: frames} that writer must have on disk for the
                 step's output to be there (empty: written whole by the step itself)
        flushed  {writer: frames on disk} at the last commit
        records  [{"step": i, ...}]: what each step produced, for the command to finish with

    Each :meth:`commit` replaces the file atomically (:func:`write_ledger`), so a kill
    at any moment leaves the state of the last commit; :meth:`trusted` then keeps the
    steps whose output is wholly on disk.
    """

    def __init__(self, store: str | os.PathLike, name: str = LEDGER_NAME):
        self.store = os.fspath(store)
        self.name = name
        self.state: dict[str, Any] | None = None
        self._commits = 0  # of this run (the fault injection counts them)
        self._in_file = False  # the file holds exactly self.state in JSON lines: a commit appends

    def load(self) -> bool:
        """Read the file; False when there is none, or it is unreadable or holds no state of this form."""
        p = ledger_path(self.store, self.name)
        try:
            with fsspec.open(p, "r") as fh:
                state = _parse_ledger(fh.read())
        except (FileNotFoundError, UnicodeDecodeError):
            state = None
        self.state = state if isinstance(state, dict) and _STATE_KEYS <= state.keys() else None
        self._in_file = False  # the first commit writes the whole file (a one-object form, a torn line, trusted())
        return self.state is not None

    def check_params(self, params: Any, what: str) -> None:
        """A one-line :class:`StoreError` when the loaded run was started with other ``params``
        (``what``: e.g. ``"view 'perturbed/x' was"``)."""
        if self.state is not None and self.state.get("params") != params:
            raise StoreError(f"{self.store}: {what} started with other options ({self.state.get('params')}); "
                             "use the same options or --overwrite")

    def begin(self, params: Any, writers: Iterable[str] = ()) -> None:
        """A new run with nothing done (``writers``: the names whose flushed frames are tracked); written."""
        self.state = {"params": params, "done": 0, "needs": [], "flushed": {w: 0 for w in writers}, "records": []}
        write_ledger(self.store, self.state, self.name)
        self._in_file = _is_local(ledger_path(self.store, self.name))

    @property
    def done(self) -> int:
        return self.state["done"]

    @property
    def flushed(self) -> dict[str, int]:
        return self.state["flushed"]

    @property
    def records(self) -> list[dict]:
        return self.state["records"]

    def trusted(self) -> int:
        """Forget the first step whose output is not wholly flushed and every later one (in
        memory); returns the step to continue from."""
        s = self.state
        first = next((i for i, need in enumerate(s["needs"])
                      if any(n > s["flushed"].get(w, 0) for w, n in need.items())), s["done"])
        s["needs"] = s["needs"][:first]
        s["records"] = [r for r in s["records"] if r["step"] < first]
        s["done"] = first
        self._in_file = False  # the file still holds the steps forgotten: the next commit rewrites it
        return first

    def commit(self, records: Iterable[dict] = (), needs: dict[str, int] | None = None,
               flushed: dict[str, int] | None = None) -> None:
        """Step ``done`` is finished: its ``records``, the frames each writer must have on disk
        for it (``needs``) and the writers' frames on disk now (``flushed``); written atomically."""
        s = self.state
        step = s["done"]
        recs = [{**r, "step": step} for r in records]
        need = {w: int(n) for w, n in (needs or {}).items()}
        now = {w: int(n) for w, n in (flushed or {}).items()}
        s["records"].extend(recs)
        s["needs"].append(need)
        s["flushed"].update(now)
        s["done"] = step + 1
        if self._in_file:
            with open(_local(ledger_path(self.store, self.name)), "a") as fh:
                fh.write(_step_line(recs, need, now) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        else:
            write_ledger(self.store, s, self.name)
            self._in_file = _is_local(ledger_path(self.store, self.name))
        self._commits += 1
        if _fail_after is not None and self._commits >= _fail_after:
            raise RuntimeError("injected failure (test)")

    def remove(self) -> None:
        """Remove the file and the temp files of its killed writes (:func:`remove_ledger`)."""
        remove_ledger(self.store, self.name)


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
            if ZARR_PARTIAL.search(f):
                try:
                    os.remove(os.path.join(dirpath, f))
                    n += 1
                except FileNotFoundError:  # pragma: no cover
                    pass
    return n
