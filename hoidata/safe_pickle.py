"""Restricted unpickling: pickles are untrusted input.

A pickle can name any importable callable and have it called while loading
(``os.system`` is the classic). :class:`RestrictedUnpickler` resolves only the
``(module, name)`` globals it is given and refuses everything else with an
:class:`~hoidata.errors.InputError` naming the file and the global. Nothing in a
refused file runs.

Allow-lists map a global to the object that stands in for it, so a file that
names ``chumpy.ch.Ch`` can be read without chumpy (see :mod:`hoidata.mano`).
"""

from __future__ import annotations

import codecs
import copyreg
import hashlib
import io
import math
import os
import pickle
import struct
import sys
from typing import Any, Mapping

import numpy as np

from .errors import InputError


def _latin1_encode(text: str, encoding: str = "latin1") -> bytes:
    """Stand-in for ``_codecs.encode`` (how Python 3 writes bytes at protocol 2).

    Only the latin-1 round trip is allowed; any other codec is refused.
    """
    if encoding not in ("latin1", "latin-1", "iso-8859-1") or not isinstance(text, str):
        raise pickle.UnpicklingError("_codecs.encode is only allowed as a latin-1 bytes literal")
    return codecs.encode(text, "latin1")


def _reconstructor(cls: type, base: type, state: Any) -> Any:
    """Stand-in for ``copyreg._reconstructor``: only for allow-listed classes (checked by caller)."""
    return copyreg._reconstructor(cls, base, state)


def _numpy_scalar(dtype: np.dtype, data: Any = None) -> Any:
    # numpy.core.multiarray.scalar(dtype, bytes); refuse object scalars
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise pickle.UnpicklingError("numpy object scalars are not allowed")
    if isinstance(data, str):
        data = data.encode("latin1")
    return np.frombuffer(data, dtype=dtype, count=1)[0]


def _numpy_reconstruct(subtype: type, shape: Any, dtype: Any) -> np.ndarray:
    if subtype is not np.ndarray:
        raise pickle.UnpicklingError("only plain numpy.ndarray may be reconstructed")
    try:  # numpy always writes (0,): the data and the real shape come after, with __setstate__
        empty = int(np.prod(shape, dtype=np.float64)) <= 1
    except (TypeError, ValueError):
        empty = False
    if not empty:
        raise pickle.UnpicklingError(f"numpy _reconstruct with shape {str(shape)[:40]} (numpy writes (0,)): "
                                     "refused before allocating it")
    return np.ndarray.__new__(np.ndarray, shape, dtype)


def _numpy_dtype(*args: Any) -> np.dtype:
    return np.dtype(*args)


#: Plain numpy arrays and scalars, as any numpy (1.x: ``numpy.core``, 2.x: ``numpy._core``) pickles them.
NUMPY_GLOBALS: dict[tuple[str, str], Any] = {
    ("numpy.core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy.core.multiarray", "scalar"): _numpy_scalar,
    ("numpy._core.multiarray", "scalar"): _numpy_scalar,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _numpy_dtype,
    ("_codecs", "encode"): _latin1_encode,
}

#: Harmless builtins a Python 2 or 3 pickle may name.
BUILTIN_GLOBALS: dict[tuple[str, str], Any] = {
    ("__builtin__", "set"): set,
    ("builtins", "set"): set,
    ("__builtin__", "frozenset"): frozenset,
    ("builtins", "frozenset"): frozenset,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
}


class _Restricted:
    """The allow-list of :class:`RestrictedUnpickler` and :class:`ViewUnpickler`."""

    def _restrict(self, allowed: Mapping[tuple[str, str], Any], source: str) -> None:
        self._allowed = dict(allowed)
        self._source = source
        allowed_values = {id(v) for v in self._allowed.values()}

        def checked_reconstructor(cls: type, base: type, state: Any) -> Any:
            if id(cls) not in allowed_values or id(base) not in allowed_values:
                raise pickle.UnpicklingError("copy_reg._reconstructor on a class outside the allow-list")
            return _reconstructor(cls, base, state)

        self._allowed[("copy_reg", "_reconstructor")] = checked_reconstructor
        self._allowed[("copyreg", "_reconstructor")] = checked_reconstructor

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise InputError(self._source, f"pickled global {module}.{name}",
                             "refused: not an allowed class (the file may be corrupt or hostile)") from None

    def persistent_load(self, pid: Any) -> Any:  # pragma: no cover - no persistent ids in our formats
        raise InputError(self._source, "pickle", "persistent ids are not allowed")


class RestrictedUnpickler(_Restricted, pickle.Unpickler):
    """An unpickler that resolves only allow-listed globals.

    ``allowed`` maps ``(module, name)`` to the object used in its place.
    ``copy_reg._reconstructor`` is honoured only when both classes it is given are
    themselves allow-listed values.
    """

    def __init__(self, file: io.BufferedIOBase, allowed: Mapping[tuple[str, str], Any],
                 source: str = "<pickle>", encoding: str = "latin1"):
        super().__init__(file, encoding=encoding)
        self._restrict(allowed, source)


#: A byte string this long or longer in a pickle :class:`ViewUnpickler` reads is not copied.
VIEW_BYTES = 1 << 16


class _ArrayShell:
    """What numpy's ``_reconstruct`` gives in a :class:`ViewUnpickler`: the empty array numpy
    makes (:func:`_numpy_reconstruct`, its checks included) and, once its state is set
    (pickle's BUILD), the array; where the state's data is a view of the pickle's buffer
    (a large byte string), an array viewing it. :func:`_unshell` puts the arrays in place."""

    __slots__ = ("empty", "array")

    def __init__(self, *args: Any):
        self.empty = _numpy_reconstruct(*args)
        self.array = self.empty

    def __setstate__(self, state: Any) -> None:
        raw = state[-1] if isinstance(state, tuple) and len(state) in (4, 5) else None
        if isinstance(raw, memoryview):
            shape, dtype, fortran = state[-4], state[-3], state[-2]
            # numpy's own reading swaps non-native byte orders to native: it does that here too
            if (isinstance(dtype, np.dtype) and dtype.isnative and not dtype.hasobject and dtype.itemsize
                    and isinstance(shape, tuple)
                    and all(isinstance(k, int) and k >= 0 for k in shape)
                    and math.prod(shape) * dtype.itemsize == raw.nbytes and (len(state) == 4 or state[0] == 1)):
                a = np.frombuffer(raw, dtype=dtype).reshape(shape, order="F" if fortran else "C")
                if a.flags.aligned:  # else numpy's own copy: an unaligned array is slow to use
                    self.array = a
                    return
            state = state[:-1] + (raw.tobytes(),)  # numpy's checks and words for anything else
        self.empty.__setstate__(state)
        self.array = self.empty


class ViewUnpickler(_Restricted, pickle._Unpickler):
    """:class:`RestrictedUnpickler` on Python's pure-Python unpickler, over a
    :class:`BufferReader`: a byte string of :data:`VIEW_BYTES` or more outside a frame
    (numpy's array data, ``BINBYTES``/``BINBYTES8``) is a view of the reader's buffer, and the
    array pickled with it views it too (:class:`_ArrayShell`), where the C unpickler copies
    it into a new ``bytes`` (~10 ms per GRAB file of 80 MB contact labels, docs/benchmarks.md).
    Use through :func:`loads_pickle` (``views=True``), which puts the arrays in place."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, reader: "BufferReader", allowed: Mapping[tuple[str, str], Any], source: str = "<pickle>"):
        super().__init__(reader, encoding="latin1")
        self._reader = reader
        self._restrict({k: (_ArrayShell if v is _numpy_reconstruct else v) for k, v in allowed.items()}, source)

    def _payload(self, n: int) -> Any:
        frame = self._unframer.current_frame
        if frame is not None:
            with frame.getbuffer() as b:
                in_frame = frame.tell() < b.nbytes
            if not in_frame:
                self._unframer.current_frame = None  # as the unframer does on reading past it
        if n < VIEW_BYTES or self._unframer.current_frame is not None:
            return self.read(n)
        return self._reader.view(n)

    def _load_binbytes(self) -> None:
        (n,) = struct.unpack("<I", self.read(4))
        self.append(self._payload(n))

    def _load_binbytes8(self) -> None:
        (n,) = struct.unpack("<Q", self.read(8))
        if n > sys.maxsize:
            raise pickle.UnpicklingError("BINBYTES8 exceeds system's maximum size of %d bytes" % sys.maxsize)
        self.append(self._payload(n))

    dispatch[pickle.BINBYTES[0]] = _load_binbytes
    dispatch[pickle.BINBYTES8[0]] = _load_binbytes8


def _unshell(obj: Any, seen: dict[int, Any]) -> Any:
    """``obj`` with every :class:`_ArrayShell` replaced by its array and every view of the
    pickle's buffer left outside an array copied into ``bytes`` (containers in place, once each)."""
    if isinstance(obj, _ArrayShell):
        obj = obj.array
    if isinstance(obj, memoryview):
        return obj.tobytes()
    if not isinstance(obj, (dict, list, tuple, np.ndarray)) or (isinstance(obj, np.ndarray) and not obj.dtype.hasobject):
        return obj
    if id(obj) in seen:
        return seen[id(obj)]
    seen[id(obj)] = obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            obj[k] = _unshell(v, seen)
    elif isinstance(obj, list):
        obj[:] = [_unshell(v, seen) for v in obj]
    elif isinstance(obj, tuple):
        seen[id(obj)] = obj = tuple(_unshell(v, seen) for v in obj)
    else:
        for idx in np.ndindex(obj.shape):
            obj[idx] = _unshell(obj[idx], seen)
    return obj


def load_pickle(path: str | os.PathLike, allowed: Mapping[tuple[str, str], Any],
                *, return_sha256: bool = False, max_bytes: int | None = None) -> Any:
    """Load ``path`` through :class:`RestrictedUnpickler` (latin-1, as Python 2 files need).

    Returns the object, or ``(object, sha256 hex)`` when ``return_sha256``. A file larger
    than ``max_bytes`` (what the format can hold) is refused before it is read.
    Raises :class:`InputError` naming the file for a missing, truncated or refused file.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            if max_bytes is not None:
                size = os.fstat(fh.fileno()).st_size
                if size > max_bytes:
                    raise InputError(path, "pickle", f"{size / 1e6:,.1f} MB: more than this format holds "
                                                     f"(at most {max_bytes / 1e6:,.1f} MB); refused before reading")
                data = fh.read(max_bytes + 1)
            else:
                data = fh.read()
    except OSError as err:
        raise InputError(path, None, f"cannot read: {err.strerror or err}") from None
    obj = loads_pickle(data, allowed, source=path)
    if return_sha256:
        return obj, hashlib.sha256(data).hexdigest()
    return obj


class BufferReader:
    """A read-only binary file over a buffer: ``read``, ``readinto``, ``readline``. What a
    reader asks for is copied out once; a ``bytes`` or ``bytearray`` buffer itself is never
    copied (``io.BytesIO`` copies anything but ``bytes``; another buffer type is copied once,
    into ``bytes``). ``pos``: the offset read next."""

    def __init__(self, buf: Any, pos: int = 0):
        self._buf = buf if isinstance(buf, (bytes, bytearray)) else memoryview(buf).cast("B").tobytes()
        self._mv = memoryview(self._buf)
        self.pos = pos

    def _end(self, n: int | None) -> int:
        return len(self._mv) if n is None or n < 0 else min(len(self._mv), self.pos + n)

    def read(self, n: int | None = -1) -> bytes:
        end = self._end(n)
        out = self._mv[self.pos:end].tobytes()
        self.pos = max(self.pos, end)
        return out

    def view(self, n: int) -> memoryview:
        """The next ``n`` bytes as a view of the buffer (not copied); EOFError when fewer are left."""
        if len(self._mv) - self.pos < n:
            raise EOFError("pickle data was truncated")
        out = self._mv[self.pos:self.pos + n]
        self.pos += n
        return out

    def readinto(self, b: Any) -> int:
        dst = memoryview(b).cast("B")
        k = max(0, min(len(dst), len(self._mv) - self.pos))
        dst[:k] = self._mv[self.pos:self.pos + k]
        self.pos += k
        return k

    def readline(self, size: int | None = -1) -> bytes:
        end = self._end(size)
        i = self._buf.find(b"\n", self.pos, end)
        return self.read((i + 1 if i >= 0 else end) - self.pos)


def loads_pickle(data: Any, allowed: Mapping[tuple[str, str], Any], source: str = "<pickle>",
                 offset: int = 0, views: bool = False) -> Any:
    """Like :func:`load_pickle` for a pickle already in memory: ``data[offset:]``, read in place
    (``bytes`` through ``io.BytesIO``, whose C ``readline`` text pickles need; any other buffer
    through :class:`BufferReader`).

    ``views``: for a ``bytearray`` holding a binary pickle (protocol 2 on), numpy arrays whose
    data is :data:`VIEW_BYTES` or more are views of ``data`` (writable), not copies
    (:class:`ViewUnpickler`); the values are those of the C unpickler (tested), and a pickle
    the in-place reading fails on is read again by the C unpickler, whose value or error is
    the answer (a refused global is refused by both, in the same words)."""
    view = views and isinstance(data, bytearray) and data[offset:offset + 1] == pickle.PROTO
    if isinstance(data, bytes):
        fh = io.BytesIO(data)  # shares the bytes, no copy
        fh.seek(offset)
    else:
        fh = BufferReader(data, offset)
    if view:
        try:
            return _unshell(ViewUnpickler(fh, allowed, source=source).load(), {})
        except InputError:
            raise
        except Exception:  # anything else: the C unpickler reads it again, and words any error
            fh = BufferReader(data, offset)
    try:
        return RestrictedUnpickler(fh, allowed, source=source).load()
    except InputError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
            IndexError, KeyError, MemoryError, UnicodeDecodeError, struct.error) as err:
        raise InputError(source, "pickle", f"not a readable pickle ({type(err).__name__}: {err})") from None


def sha256_file(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(block), b""):
            h.update(chunk)
    return h.hexdigest()
