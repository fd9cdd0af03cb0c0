"""hoidata.cache: digests against hashlib directly, eviction order, build calls."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from hoidata.cache import BoundedCache, array_digest


def test_array_digest_is_blake2b_of_dtype_shape_bytes_and_extra():
    a = np.arange(6, dtype=np.float64).reshape(2, 3)
    b = np.array([1, 2], dtype=np.int64)
    h = hashlib.blake2b(digest_size=16)
    h.update(b"('<f8', (2, 3))")
    h.update(a.tobytes())
    h.update(b"('<i8', (2,))")
    h.update(b.tobytes())
    h.update(b"('tag', 0.5)")
    assert array_digest(a, b, extra=("tag", 0.5)) == h.digest()


def test_array_digest_separates_dtype_shape_layout_and_extra():
    a = np.arange(6, dtype=np.float64).reshape(2, 3)
    assert array_digest(a) == array_digest(a.copy())
    assert array_digest(a) == array_digest(np.asfortranarray(a))  # values, not memory layout
    assert array_digest(a.T) != array_digest(a.reshape(3, 2))
    assert array_digest(a) != array_digest(a.reshape(3, 2))
    assert array_digest(a) != array_digest(a.astype(np.float32))
    assert array_digest(a, extra=("x",)) != array_digest(a, extra=("y",))


def test_bounded_cache_keeps_the_most_recently_used():
    c = BoundedCache(2)
    built = []

    def make(k):
        def build():
            built.append(k)
            return None if k == "none" else k * 2
        return build

    assert c.get("a", make("a")) == "aa"
    assert c.get("b", make("b")) == "bb"
    assert c.get("a", make("a")) == "aa"  # a used last: b goes next
    assert c.get("c", make("c")) == "cc"
    assert "a" in c and "c" in c and "b" not in c and len(c) == 2
    assert built == ["a", "b", "c"]
    assert c.get("none", make("none")) is None and c.get("none", make("none")) is None
    assert built == ["a", "b", "c", "none"]  # None is kept, not rebuilt
    c.clear()
    assert len(c) == 0


def test_bounded_cache_membership_is_not_a_use():
    c = BoundedCache(2)
    c.get(1, lambda: 1)
    c.get(2, lambda: 2)
    assert 1 in c
    c.get(3, lambda: 3)
    assert 1 not in c and 2 in c


def test_bounded_cache_size_must_be_positive():
    with pytest.raises(ValueError, match="at least 1"):
        BoundedCache(0)
