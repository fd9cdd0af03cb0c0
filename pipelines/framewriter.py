"""Append per-frame arrays to a split in whole chunks, resumably.

Sequences arrive in a fixed order with lengths known only after they are computed,
so frame offsets are cumulative. :class:`SplitWriter` buffers frames and writes only
whole chunks (every chunk is written once, complete, by one writer: no
read-modify-write, no two writers on a chunk). ``flushed`` (a multiple of the chunk
size until the final flush) is what a resumed run can trust; frames below it are
never rewritten. :func:`begin_view` / :func:`end_view` bracket the writing of a whole
view (incomplete until every frame of the split is on disk).
"""

from __future__ import annotations

import os
import uuid

import numpy as np

from hoidata.errors import StoreError
from hoidata.store import FRAME_SPECS, ArraySpec, create_frame_array, json_safe, remove_view


class SplitWriter:
    """Chunk-aligned appender for the per-frame arrays of one split (or view).

    Parameters
    ----------
    group : the zarr group of the split.
    specs : array name -> :class:`ArraySpec`.
    chunk : frames per chunk.
    flushed : frames already on disk (from the ledger when resuming).
    start : absolute frame index of the first frame that will be appended
        (``<= flushed`` when resuming: frames below ``flushed`` are dropped, not rewritten).
    """

    def __init__(self, group, specs: dict[str, ArraySpec], chunk: int, flushed: int = 0, start: int = 0,
                 create: bool = True):
        self.group = group
        self.specs = specs
        self.chunk = int(chunk)
        self.flushed = int(flushed)
        self.buf_start = int(start)
        self.total = int(start)
        self._parts: dict[str, list[np.ndarray]] = {name: [] for name in specs}
        if create:
            for name, spec in specs.items():
                create_frame_array(group, name, spec, 0, self.chunk)
        self._arrays = {name: group[name] for name in specs}
        self._files = {name: ChunkFiles.of(arr) for name, arr in self._arrays.items()}

    def append(self, arrays: dict[str, np.ndarray]) -> int:
        """Buffer ``n`` frames (every spec'd array, same length); returns their absolute offset.

        The arrays are kept, not copied, until their frames are written: they must not change
        after this call."""
        lengths = {len(arrays[name]) for name in self.specs}
        if len(lengths) != 1:
            raise ValueError(f"arrays of different lengths: {sorted(lengths)}")
        n = lengths.pop()
        offset = self.total
        for name, spec in self.specs.items():
            self._parts[name].append(np.asarray(arrays[name], dtype=spec.dtype))
        self.total += n
        return offset

    def flush(self, final: bool = False) -> int:
        """Write every whole chunk buffered (all frames when ``final``); returns ``flushed``."""
        end = self.total if final else (self.total // self.chunk) * self.chunk
        if end <= self.flushed:
            if final:
                self._resize(self.total)
            return self.flushed
        lo = max(self.flushed, self.buf_start)
        if final:
            self._resize(self.total)
        else:
            self._reserve(end)
        a, b = lo - self.buf_start, end - self.buf_start  # the rows to write, of the buffered ones
        for name in self.specs:
            parts = self._parts[name]
            if not parts:
                continue
            files = self._files[name]
            if files is not None and lo % self.chunk == 0:
                # chunk by chunk from the parts: a chunk inside one part is a view of it, so
                # the frames are not copied into one array first (a pass over all the data)
                for k in range(a, b, self.chunk):
                    files.write_chunk((lo + k - a) // self.chunk, _rows(parts, k, min(k + self.chunk, b)))
            else:
                self._arrays[name][lo:end] = _rows(parts, a, b)
            self._parts[name] = _rest(parts, b)
        self.buf_start = end
        self.flushed = end
        return self.flushed

    def _resize(self, n: int) -> None:
        for name, spec in self.specs.items():
            arr = self._arrays[name]
            if arr.shape[0] != n:
                arr.resize((n,) + spec.tail)

    def _reserve(self, n: int) -> None:
        """At least ``n`` rows, growing by doubling: each resize rewrites every array's metadata
        (~1 ms each), so growing by what each flush needs cost prepare a second per 1,000 of
        them; the final flush cuts the arrays to the frames written (unwritten chunks are
        never stored, so the bytes are those of arrays grown exactly)."""
        have = min(self._arrays[name].shape[0] for name in self.specs)
        if have < n:
            want = max(n, 2 * have, 16 * self.chunk)
            self._resize(-(-want // self.chunk) * self.chunk)


def _rows(parts: list[np.ndarray], a: int, b: int) -> np.ndarray:
    """Rows ``a..b-1`` of the concatenation of ``parts``: a view where one part holds them all."""
    pieces, at = [], 0
    for p in parts:
        lo, hi = max(a, at), min(b, at + len(p))
        if lo < hi:
            pieces.append(p[lo - at:hi - at])
        at += len(p)
        if at >= b:
            break
    return pieces[0] if len(pieces) == 1 else np.concatenate(pieces, axis=0)


def _rest(parts: list[np.ndarray], b: int) -> list[np.ndarray]:
    """The parts' rows from ``b`` on (views)."""
    out, at = [], 0
    for p in parts:
        if at + len(p) > b:
            out.append(p[max(0, b - at):])
        at += len(p)
    return out


class ChunkFiles:
    """Whole chunks of a zarr v3 array in a local store, encoded and written as zarr writes
    them, without zarr's per-chunk machinery (a fill-value chunk built and copied into, its
    emptiness tested, an event-loop round trip: twice blosc's own cost; measured in
    docs/benchmarks.md). Only for the layout the store's per-frame arrays have: a regular
    grid chunked along the first axis only, default "/" chunk keys, little-endian bytes then
    blosc; :meth:`of` gives None for anything else, which zarr then writes.

    The bytes are zarr's: the last chunk padded with the fill value, a chunk that is all
    fill value not stored (an old file of it removed), every file written to a temporary
    name zarr's own writes use (``<chunk>.<hex>.partial``, which ``--resume`` clears) and
    renamed into place. Tested file for file against zarr's writes (tests/test_prepare_speed_paths.py).
    """

    def __init__(self, arr, folder: str, codec):
        self.arr = arr
        self.folder = folder
        self.codec = codec
        self.chunk_shape = tuple(arr.metadata.chunks)
        self.dtype = np.dtype(arr.dtype).newbyteorder("<")
        self.fill = arr.metadata.fill_value
        self._made: set[str] = set()  # chunk folders made by this writer

    @classmethod
    def of(cls, arr) -> "ChunkFiles | None":
        from numcodecs import Blosc
        from zarr.codecs import BloscCodec, BytesCodec
        from zarr.core.chunk_key_encodings import DefaultChunkKeyEncoding
        from zarr.storage import LocalStore

        meta = arr.metadata
        store = arr.store_path.store
        if getattr(meta, "zarr_format", None) != 3 or not isinstance(store, LocalStore):
            return None
        codecs = tuple(meta.codecs)
        endian = getattr(codecs[0], "endian", None) if codecs else None
        one_byte = np.dtype(arr.dtype).itemsize == 1  # zarr records no byte order for these
        if (len(codecs) != 2 or not isinstance(codecs[0], BytesCodec)
                or not (one_byte or (endian is not None and endian.value == "little"))
                or not isinstance(codecs[1], BloscCodec)
                or not isinstance(meta.chunk_key_encoding, DefaultChunkKeyEncoding)
                or meta.chunk_key_encoding.separator != "/" or arr.config.order != "C"
                or arr.config.write_empty_chunks or tuple(meta.chunks[1:]) != tuple(arr.shape[1:])
                or np.dtype(arr.dtype).kind not in "biuf"
                or (np.dtype(arr.dtype).kind == "f" and meta.fill_value == 0)):  # zarr tells -0.0 from 0.0
            return None
        b = codecs[1]
        shuffle = {"noshuffle": Blosc.NOSHUFFLE, "shuffle": Blosc.SHUFFLE, "bitshuffle": Blosc.BITSHUFFLE}
        codec = Blosc(cname=b.cname.value, clevel=b.clevel, shuffle=shuffle[b.shuffle.value],
                      blocksize=b.blocksize, typesize=b.typesize)
        return cls(arr, os.path.join(str(store.root), arr.store_path.path), codec)

    def _empty(self, block: np.ndarray) -> bool:
        """All fill value, as zarr tests it (NaN equal to NaN); the first value decides
        nearly every chunk of frames without a pass over the rest."""
        nan_fill = self.dtype.kind == "f" and np.isnan(self.fill)
        first = block.flat[0] if block.size else self.fill
        if not (np.isnan(first) if nan_fill else first == self.fill):
            return False
        if nan_fill:
            return bool(np.isnan(block).all())
        return bool((block == self.fill).all())

    def write(self, first_chunk: int, rows: np.ndarray) -> None:
        """Write ``rows`` (frames from chunk ``first_chunk`` on; whole chunks but the last)."""
        n = self.chunk_shape[0]
        for k in range(0, len(rows), n):
            self.write_chunk(first_chunk + k // n, rows[k:k + n])

    def write_chunk(self, index: int, block: np.ndarray) -> None:
        """Write chunk ``index`` from ``block`` (its frames: all of them, or the last chunk's)."""
        n = self.chunk_shape[0]
        block = np.asarray(block, self.dtype)
        if len(block) < n:  # the last chunk, padded as zarr pads it
            full = np.full(self.chunk_shape, self.fill, self.dtype)
            full[:len(block)] = block
            block = full
        key = self.arr.metadata.encode_chunk_key((index,) + (0,) * (block.ndim - 1))
        path = os.path.join(self.folder, key)
        if self._empty(block):
            if os.path.exists(path):
                os.remove(path)
            return
        data = self.codec.encode(np.ascontiguousarray(block))
        folder = os.path.dirname(path)
        if folder not in self._made:
            os.makedirs(folder, exist_ok=True)
            self._made.add(folder)
        tmp = f"{path}.{uuid.uuid4().hex}.partial"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)


#: The per-frame arrays of a prediction view.
PREDICTION_SPECS = {k: FRAME_SPECS[k] for k in ("hand/verts", "hand/joints")}


def begin_view(split, view: str, attrs: dict, overwrite: bool, specs: dict | None = None) -> SplitWriter:
    """Create ``view`` in ``split`` (a :class:`hoidata.Split` of a store opened with
    ``mode="r+"``), refusing to replace one without ``overwrite``, and return a
    :class:`SplitWriter` for its per-frame arrays (``specs``, default the prediction arrays);
    the view is marked incomplete until :func:`end_view`."""
    sg = split.group
    if view in sg:
        if not overwrite:
            raise StoreError(f"{split.store.path}: view {view!r} already exists in {split.name}; "
                             "use --overwrite to replace it")
        remove_view(sg, view)
    vg = sg.require_group(view)
    vg.attrs.update(json_safe({**attrs, "complete": False}))
    return SplitWriter(vg, specs or PREDICTION_SPECS, split.chunk)


def end_view(split, view: str, writer: SplitWriter) -> None:
    """Flush the last frames of ``view`` and mark it complete, once it holds every frame of the split."""
    writer.flush(final=True)
    if writer.total != len(split):
        raise RuntimeError(f"view {view!r} got {writer.total} frames, the split has {len(split)}")
    split.group[view].attrs["complete"] = True
