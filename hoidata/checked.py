"""Checked reads of a store's arrays: a missing or damaged chunk is a one-line error, never data.

Zarr returns an array's fill value for a chunk absent from the store (hoi's NaN and -1, which
a command would then average or index with), and blosc may decode a chunk cut short into
garbage, or crash, instead of raising. :class:`CheckedArray` lists an array's chunk keys once
and checks every chunk a read touches (present; stored size equal to its blosc header's)
before decoding; :func:`checked` wraps a group or an array. Every command reads its inputs
this way, through :mod:`hoidata.reader` (docs/store.md).
"""

from __future__ import annotations

import numpy as np

from .errors import StoreError

def _last_codec_is_blosc(arr) -> bool:
    """The stored chunk is a blosc frame (hoi's arrays: bytes then blosc; not strings)."""
    try:
        codecs = arr.metadata.codecs
        import zarr

        return bool(codecs) and isinstance(codecs[-1], zarr.codecs.BloscCodec) and arr.dtype.kind in "biuf"
    except Exception:
        return False


def _fill_is_never_data(arr) -> bool:
    """True when the array's fill value is one no valid data holds (hoi's NaN for floats, -1 for
    ints), so a chunk absent from the store is damage, not a chunk of fill values that zarr
    left unwritten. Booleans (fill False) and arrays of other writers with a real fill value
    (0, ...) may legitimately lack chunks: zarr does not store a chunk equal to its fill value."""
    fv = arr.fill_value
    kind = arr.dtype.kind
    try:
        if kind == "f":
            return bool(np.isnan(fv))
        if kind in "iu":
            return int(fv) < 0
    except (TypeError, ValueError):
        return False
    return False


class CheckedArray:
    """Reads of one input array that refuse a missing or damaged chunk with a one-line
    :class:`StoreError` naming the array, the chunk and its frames, instead of returning fill
    values (a missing chunk reads as NaN or -1) or a codec's internal error.

    The chunk keys present are listed once per array (on the first read), not per read; each
    read then checks the chunks its selection touches against that set. Supports the reads
    the commands do: ``a[...]`` with slices, integers and index arrays, and
    ``get_orthogonal_selection``.
    """

    def __init__(self, arr, store_path: str = "", missing: bool = True, headers: bool | None = None):
        self._arr = arr
        self._store_path = store_path
        self._present: set[str] | None = None
        # missing=False: the caller has verified the chunks already (e.g. dask tasks of a command
        # whose client did); codec errors are still named
        self._check_missing = missing and _fill_is_never_data(arr)
        self._check_headers = (missing if headers is None else headers) and _last_codec_is_blosc(arr)
        self._headers_ok: set[tuple[int, ...]] = set()

    # pass-through of the metadata callers use
    shape = property(lambda self: self._arr.shape)
    dtype = property(lambda self: self._arr.dtype)
    chunks = property(lambda self: self._arr.chunks)
    ndim = property(lambda self: self._arr.ndim)
    attrs = property(lambda self: self._arr.attrs)
    path = property(lambda self: self._arr.path)
    metadata = property(lambda self: self._arr.metadata)

    def __len__(self) -> int:
        return int(self._arr.shape[0]) if self._arr.ndim else 0

    def __array__(self, dtype=None, copy=None):
        out = self[...]
        return out if dtype is None else out.astype(dtype)

    def _where(self) -> str:
        return f"{self._store_path}: {self._arr.path}" if self._store_path else self._arr.path

    def _keys(self) -> set[str]:
        if self._present is None:
            from zarr.core.sync import sync

            sp = self._arr.store_path
            prefix = f"{sp.path}/" if sp.path else ""

            async def listed():
                return [k async for k in sp.store.list_prefix(prefix)]

            self._present = {k[len(prefix):] for k in sync(listed())}
        return self._present

    def _axis_chunks(self, sel, axis: int) -> np.ndarray:
        n, c = int(self._arr.shape[axis]), int(self._arr.chunks[axis])
        if isinstance(sel, slice):
            idx = np.arange(n)[sel]
        elif sel is Ellipsis or sel is None:
            idx = np.arange(n)
        else:
            idx = np.asarray(sel)
            if idx.dtype == bool:
                idx = np.flatnonzero(idx)
            idx = np.where(idx.astype(np.int64) < 0, idx.astype(np.int64) + n, idx.astype(np.int64)).ravel()
            idx = idx[(idx >= 0) & (idx < n)]
        return np.unique(idx // max(c, 1)) if len(idx) else np.zeros(0, np.int64)

    def _normalise(self, sel) -> tuple:
        sel = sel if isinstance(sel, tuple) else (sel,)
        if any(s is Ellipsis for s in sel):
            i = next(i for i, s in enumerate(sel) if s is Ellipsis)
            sel = sel[:i] + (slice(None),) * (self._arr.ndim - len(sel) + 1) + sel[i + 1:]
        return tuple(sel) + (slice(None),) * (self._arr.ndim - len(sel))

    def _touched(self, sel: tuple) -> list[tuple[int, ...]]:
        import itertools

        per_axis = [self._axis_chunks(s, ax) for ax, s in enumerate(sel)]
        return [tuple(int(i) for i in c) for c in itertools.product(*per_axis)]

    def _describe(self, coords: tuple[int, ...]) -> str:
        key = self._arr.metadata.encode_chunk_key(coords)
        if not coords:
            return f"chunk {key}"
        c0 = int(self._arr.chunks[0])
        a = coords[0] * c0
        b = min(int(self._arr.shape[0]), a + c0) - 1
        return f"chunk {key} (frames {a}-{b})"

    def _check(self, sel: tuple) -> list[tuple[int, ...]]:
        touched = self._touched(sel)
        if self._check_missing and touched:
            keys = self._keys()
            for coords in touched:
                if self._arr.metadata.encode_chunk_key(coords) not in keys:
                    raise StoreError(f"{self._where()}: {self._describe(coords)}: missing (it would read as fill "
                                     "values; a damaged store, hoi validate lists what is wrong)")
        if self._check_headers:
            self._check_blosc([c for c in touched if c not in self._headers_ok])
        return touched

    def _check_blosc(self, todo: list[tuple[int, ...]]) -> None:
        """A blosc frame's header states its compressed and decoded sizes; a chunk cut short (or
        grown) does not match them. Checked before decoding because blosc reads past the end of
        a short buffer: it returns garbage as data, or crashes the process (seen with a chunk cut
        in half), instead of raising. 16 bytes and a size per chunk, once per chunk."""
        if not todo:
            return
        import asyncio

        from zarr.abc.store import RangeByteRequest
        from zarr.core.buffer import default_buffer_prototype
        from zarr.core.sync import sync

        sp = self._arr.store_path
        store, proto = sp.store, default_buffer_prototype()
        prefix = f"{sp.path}/" if sp.path else ""
        keys = [self._arr.metadata.encode_chunk_key(c) for c in todo]

        async def one(key):
            head = await store.get(prefix + key, prototype=proto, byte_range=RangeByteRequest(0, 16))
            if head is None:
                return None, None
            return head.to_bytes(), await store.getsize(prefix + key)

        async def all_():
            return await asyncio.gather(*(one(k) for k in keys))

        want = int(np.prod(self._arr.chunks)) * self._arr.dtype.itemsize
        for coords, (head, size) in zip(todo, sync(all_())):
            if head is None:  # absent: a fill-value chunk (or the missing check reports it)
                self._headers_ok.add(coords)
                continue
            nbytes, _, cbytes = (int(v) for v in np.frombuffer(head[4:16], "<u4")) if len(head) == 16 else (0, 0, -1)
            if cbytes != size or nbytes != want:
                sizes = (f"{size} bytes stored, its blosc header says {cbytes}" if cbytes != size else
                         f"its blosc header says {nbytes} bytes decoded, the chunk holds {want}")
                raise StoreError(f"{self._where()}: {self._describe(coords)}: unreadable (cut short or damaged: "
                                 f"{sizes}): a damaged store, hoi validate lists what is wrong")
            self._headers_ok.add(coords)

    def _read(self, fn, sel: tuple, touched: list[tuple[int, ...]]):
        try:
            return fn(sel)
        except (KeyError, IndexError, TypeError):
            raise
        except Exception as err:
            # find the chunk that does not decode (only on this error path)
            for coords in touched:
                region = tuple(slice(i * c, (i + 1) * c) for i, c in zip(coords, self._arr.chunks))
                try:
                    self._arr[region]
                except Exception as inner:
                    err = inner
                    why = " ".join(f"{type(inner).__name__}: {inner}".split())
                    raise StoreError(f"{self._where()}: {self._describe(coords)}: unreadable ({why}): a damaged "
                                     "store, hoi validate lists what is wrong") from None
            why = " ".join(f"{type(err).__name__}: {err}".split())
            raise StoreError(f"{self._where()}: unreadable ({why}): a damaged store, hoi validate lists what "
                             "is wrong") from None

    def __getitem__(self, sel):
        norm = self._normalise(sel)
        touched = self._check(norm)
        return self._read(lambda s: self._arr[sel], norm, touched)

    def get_orthogonal_selection(self, sel):
        norm = self._normalise(sel)
        touched = self._check(norm)
        return self._read(lambda s: self._arr.get_orthogonal_selection(sel), norm, touched)

    def verify(self) -> None:
        """Check that every chunk of the array exists (one listing; nothing is decoded)."""
        self._check(self._normalise(slice(None)))


class CheckedGroup:
    """A zarr group whose arrays are read through :class:`CheckedArray` (one per array, kept,
    so each array's chunk keys are listed once). ``name in g``, ``g.attrs``, ``g.path`` and
    ``g.basename`` work as on the group; ``g.group`` is the group itself (for writes)."""

    def __init__(self, group, store_path: str = "", missing: bool = True):
        self.group = group
        self._store_path = store_path
        self._missing = missing
        self._arrays: dict[str, CheckedArray] = {}

    def __getitem__(self, name: str):
        if name not in self._arrays:
            node = self.group[name]
            if not hasattr(node, "dtype"):
                return CheckedGroup(node, self._store_path, self._missing)
            self._arrays[name] = CheckedArray(node, self._store_path, self._missing)
        return self._arrays[name]

    def __contains__(self, name: str) -> bool:
        return name in self.group

    def __getattr__(self, name: str):
        if name.startswith("_") or name == "group":
            raise AttributeError(name)
        return getattr(self.group, name)


def checked(node, store_path: str = "", missing: bool = True):
    """``node`` (a zarr group or array) read through :class:`CheckedGroup` / :class:`CheckedArray`;
    ``missing=False`` skips the chunk listing (already verified) and still names codec errors."""
    if isinstance(node, (CheckedGroup, CheckedArray)):
        return node
    cls = CheckedArray if hasattr(node, "dtype") else CheckedGroup
    return cls(node, store_path, missing)
