"""Reading ``.npz`` archives safely and fast (GRAB's sequence files, docs/formats.md).

:func:`load_npz` reads every member of an ``.npz`` like ``np.load(allow_pickle=True)``,
but object members go through the restricted unpickler (:mod:`hoidata.safe_pickle`) and
what each member declares is checked against :class:`NpzLimits` before anything is read
or allocated.

Each member is read in one piece: its compressed bytes at the offset the zip central
directory (parsed by :mod:`zipfile`) and its local header give, inflated in one libdeflate
call into a buffer of the size the central directory declares, CRC-32 checked, then the
``.npy`` header and the data (or the pickle) are read from that buffer without copying it.
A member the fast path cannot read exactly (a CRC mismatch, deflate data that does not
inflate to the declared size, a declared size deflate cannot reach or of 4 GiB and more, a
local header whose signature or name disagrees with the directory, an encrypted, patched
or otherwise compressed member) is read again by :mod:`zipfile`, whose data or error is the
answer: bad files are refused with :mod:`zipfile`'s words. Figures: docs/benchmarks.md.
"""

from __future__ import annotations

import errno
import lzma
import math
import os
import struct
import zipfile
import zlib
from dataclasses import dataclass
from typing import Any, Callable

import deflate
import numpy as np

from .errors import InputError
from .safe_pickle import BUILTIN_GLOBALS, NUMPY_GLOBALS, BufferReader, loads_pickle

#: What an ``.npz`` object member may name when unpickled: plain numpy arrays and builtins.
NPZ_GLOBALS = {**NUMPY_GLOBALS, **BUILTIN_GLOBALS}
#: A zip local file header: signature, versions, flags, method, time, date, CRC, sizes, name and extra lengths.
_LOCAL_HEADER = struct.Struct("<4s2B4HL2L2H")
_LOCAL_MAGIC = b"PK\x03\x04"
#: The most a deflate stream can expand (258-byte matches in 2 bits, about 1032x).
_MAX_DEFLATE_RATIO = 1032
#: The .npy format versions numpy writes.
_NPY_VERSIONS = ((1, 0), (2, 0), (3, 0))


@dataclass(frozen=True)
class NpzLimits:
    """What each member of an ``.npz`` may declare, checked before anything is read or allocated.

    ``member_bytes(key, read)`` gives the most uncompressed bytes member ``key`` may hold
    (given the members ``read`` so far) and the words the refusal uses for that bound; it
    may raise :class:`InputError` (path None: :func:`load_npz` names the file). Members
    named in ``first`` are read before the others (e.g. the frame count the bounds scale
    with), every other member in the archive's order.
    """

    member_bytes: Callable[[str, dict], tuple[int, str]]
    first: tuple[str, ...] = ()
    max_members: int = 64


def megabytes(n: int) -> str:
    """``n`` bytes in words: ``'1,234.5 MB'``."""
    return f"{n / 1e6:,.1f} MB"


def _inflate_member(fh, info: zipfile.ZipInfo) -> bytes | bytearray | None:
    """Member ``info``'s uncompressed bytes, read at once from ``fh`` (an unbuffered binary
    file): one read of the compressed bytes, one inflate into a buffer of the declared
    size, one CRC-32. None where that does not give exactly the declared, CRC-checked
    bytes (:func:`load_npz` then asks :mod:`zipfile`)."""
    if info.flag_bits & 0x61 or info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        return None  # encrypted, patched data, or a method zipfile names in its refusal
    if info.file_size >= 1 << 32 or (info.compress_type == zipfile.ZIP_DEFLATED
                                     and info.file_size > _MAX_DEFLATE_RATIO * info.compress_size + 1024):
        return None  # libdeflate takes 32-bit sizes; deflate expands at most ~1032x: a false size
    fh.seek(info.header_offset)
    head = fh.read(_LOCAL_HEADER.size)
    if len(head) != _LOCAL_HEADER.size:
        return None
    fields = _LOCAL_HEADER.unpack(head)
    if fields[0] != _LOCAL_MAGIC:
        return None
    n_name, n_extra = fields[10], fields[11]
    name = fh.read(n_name)
    want = info.orig_filename.encode("utf-8" if info.flag_bits & 0x800 else "cp437", "replace")
    if name != want:
        return None
    fh.seek(info.header_offset + _LOCAL_HEADER.size + n_name + n_extra)
    raw = fh.read(info.compress_size)
    if len(raw) != info.compress_size:
        return None
    if info.compress_type == zipfile.ZIP_STORED:
        data = raw
    else:
        try:
            data = deflate.deflate_decompress(raw, info.file_size) if info.file_size else b""
        except deflate.DeflateError:
            return None
    if len(data) != info.file_size or deflate.crc32(data) != info.CRC:
        return None
    return data


def _member_bytes(fh, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> bytes | bytearray:
    """Member ``info``'s bytes: :func:`_inflate_member`, else :mod:`zipfile`'s read (its data or its error)."""
    data = _inflate_member(fh, info)
    if data is None:
        with zf.open(info) as member:
            data = member.read()
    return data


def _parse_npy(data: bytes | bytearray, src: str, key: str, declared: int) -> np.ndarray:
    """The array in a member's ``.npy`` bytes: object dtypes through the restricted unpickler,
    others as a read-only view of ``data`` (no copy). ``declared``: the zip entry's size."""
    fh = BufferReader(data)
    version = np.lib.format.read_magic(fh)
    if version not in _NPY_VERSIONS:
        raise InputError(src, key, f".npy format version {version[0]}.{version[1]}: not one numpy writes")
    start = fh.pos
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    else:  # 3.0 is 2.0 with a UTF-8 header: the same where the header is ASCII, as numpy writes it
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        if version == (3, 0) and max(bytes(data[start:fh.pos]), default=0) >= 0x80:
            raise InputError(src, key, ".npy 3.0 header with non-ASCII field names: not supported")
    if any(int(s) < 0 for s in shape):
        raise InputError(src, key, f"the .npy header declares a negative shape {tuple(shape)}")
    if dtype.hasobject:
        arr = loads_pickle(data, NPZ_GLOBALS, source=src, offset=fh.pos, views=True)
        if not isinstance(arr, np.ndarray):
            raise InputError(src, key, "object member does not hold an array")
        return arr
    nbytes = math.prod(int(s) for s in shape) * dtype.itemsize  # Python ints: no overflow
    if nbytes > declared:
        raise InputError(src, key, f"the .npy header declares {dtype} {tuple(shape)} ({megabytes(nbytes)}), "
                                   f"more than the member holds ({megabytes(declared)}): truncated array data")
    if len(data) - fh.pos < nbytes:
        raise InputError(src, key, "truncated array data")
    body = memoryview(data)[fh.pos:fh.pos + nbytes]
    return np.frombuffer(body, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def load_npz(path: str | os.PathLike, limits: NpzLimits | None = None) -> dict[str, Any]:
    """Read an ``.npz`` like ``np.load(allow_pickle=True)`` + ``.item()``, but safely.

    Object members are unpickled through the restricted unpickler; 0-d object
    arrays are returned as their item (GRAB's nested dicts); numeric members are views of
    the member's bytes (read-only for a stored member). Two members of one key (``a`` and
    ``a.npy``) are refused. With ``limits``, what each member's zip entry declares (its uncompressed size)
    is checked against them before it is read, so a small file that inflates to gigabytes
    (a zip bomb) is refused, naming the member, without allocating it. A numeric member's
    ``.npy`` header (shape and dtype) must fit in the bytes its zip entry declares. Every
    member's CRC-32 is checked. Every problem is an :class:`InputError` naming the file
    and the member.
    """
    src = os.fspath(path)
    out: dict[str, Any] = {}
    try:
        zf = zipfile.ZipFile(src)
    except FileNotFoundError:
        raise InputError(src, None, "file does not exist") from None
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise InputError(src, None, "a symbolic link loop (the link leads back to itself)") from None
        raise InputError(src, "npz archive", f"not readable (truncated or corrupt: {err})") from None
    except (zipfile.BadZipFile, ValueError) as err:  # ValueError: e.g. a member name that is not UTF-8
        raise InputError(src, "npz archive", f"not readable (truncated or corrupt: {err})") from None
    with zf, open(src, "rb", buffering=0) as fh:
        infos = zf.infolist()
        if limits is not None and len(infos) > limits.max_members:
            raise InputError(src, "npz archive", f"{len(infos):,} members: more than the {limits.max_members} "
                                                 "this format has (refused before reading)")
        keys = [info.filename[:-4] if info.filename.endswith(".npy") else info.filename for info in infos]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise InputError(src, twice[0], "two members hold this key (e.g. 'a' and 'a.npy'): which one is "
                                            "meant is ambiguous")
        first = [i for i, k in enumerate(keys) if limits is not None and k in limits.first]
        for i in first + [i for i in range(len(infos)) if i not in first]:
            info, key = infos[i], keys[i]
            if limits is not None:
                try:
                    limit, why = limits.member_bytes(key, out)
                except InputError as err:
                    raise InputError(src, err.field, err.message) from None
                if info.file_size > limit:
                    raise InputError(src, key, f"the zip member declares {megabytes(info.file_size)} uncompressed; "
                                               f"{why} (refused before reading: a zip bomb, or not this format)")
            try:
                arr = _parse_npy(_member_bytes(fh, zf, info), src, key, info.file_size)
            except InputError as err:  # named after the member: "FILE: rhand: pickled global ...: refused"
                if err.field in (None, "pickle", key):
                    raise InputError(src, key, err.message) from None
                raise InputError(src, f"{key}: {err.field}", err.message) from None
            except (zipfile.BadZipFile, zlib.error, lzma.LZMAError, NotImplementedError, RuntimeError, ValueError,
                    OSError, EOFError, MemoryError) as err:
                raise InputError(src, key, f"unreadable member ({err})") from None
            out[key] = arr.item() if arr.dtype.hasobject and arr.shape == () else arr
    return {k: out[k] for k in keys if k in out}
