"""A small bounded per-process cache, keyed by any hashable key or by a digest of arrays.

Used for structures that are costly to build from a mesh or a point set and asked for
again with the same arrays (voxel grids, closest-point indices, Delaunay graphs, KD-trees):
:func:`array_digest` turns arrays (dtype, shape and bytes) into a 16-byte key, and
:class:`BoundedCache` keeps the ``size`` most recently used values.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Callable, Hashable, TypeVar

import numpy as np

V = TypeVar("V")

__all__ = ["array_digest", "BoundedCache"]


def array_digest(*arrays: np.ndarray, extra: tuple = ()) -> bytes:
    """16-byte BLAKE2b digest of ``arrays`` (each one's dtype, shape and C-order bytes, in
    order) and of ``repr(extra)`` (e.g. a tag and the parameters a structure depends on).
    Arrays equal in dtype, shape and values give the same digest."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.view(np.uint8).reshape(-1).data)
    h.update(repr(extra).encode())
    return h.digest()


class BoundedCache:
    """At most ``size`` values, least recently used evicted first.

    ``get(key, build)`` returns the value kept for ``key``, or calls ``build()``, keeps its
    result (``None`` included) and returns it. ``key in cache`` does not count as a use.
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"cache size must be at least 1, got {size}")
        self.size = int(size)
        self._data: OrderedDict = OrderedDict()

    def get(self, key: Hashable, build: Callable[[], V]) -> V:
        if key in self._data:
            self._data.move_to_end(key)
            return self._data[key]
        value = build()
        self._data[key] = value
        while len(self._data) > self.size:
            self._data.popitem(last=False)
        return value

    def __contains__(self, key: Hashable) -> bool:
        return key in self._data

    def __len__(self) -> int:
        return len(self._data)

    def clear(self) -> None:
        self._data.clear()
