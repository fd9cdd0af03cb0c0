"""hoidata.npz.load_npz against numpy's own reader (np.load), and its refusals of bad files."""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from hoidata.errors import InputError
from hoidata.grab import GRAB_LIMITS
from hoidata.npz import _inflate_member, load_npz
from hoidata.safe_pickle import NUMPY_GLOBALS, BufferReader, loads_pickle


def _np_load(path) -> dict:
    """The independent reading: numpy's reader, 0-d object members as their item."""
    with np.load(path, allow_pickle=True) as d:
        return {k: d[k].item() if d[k].dtype.hasobject and d[k].shape == () else d[k] for k in d.files}


def _assert_same(a, b, where="") -> None:
    """Equal member by member: same types, dict keys, dtypes, shapes, memory order, values."""
    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
        assert a.flags.f_contiguous == b.flags.f_contiguous, where
        if a.dtype.hasobject:
            for i, (x, y) in enumerate(zip(a.flat, b.flat)):
                _assert_same(x, y, f"{where}.flat[{i}]")
        else:
            assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), where
    else:
        assert a == b or (a != a and b != b), (where, a, b)


MEMBERS = {
    "f64": np.linspace(-1, 1, 60).reshape(20, 3),
    "f32_fortran": np.asfortranarray(np.arange(24, dtype=np.float32).reshape(4, 6)),
    "i8": np.arange(-50, 50, dtype=np.int8),
    "big_endian": np.arange(7, dtype=">i4"),
    "scalar": np.array(3.5),
    "empty": np.zeros((0, 5), np.int64),
    "text": np.array("s1"),
    "nested": np.array({"params": {"transl": np.ones((5, 3)), "pose": np.arange(10.0)},
                        "name": "mug", "n": 5, "tags": {1, 2}}, dtype=object),
    "objects": np.array([3, "x", None, (1, 2)], dtype=object),
}


@pytest.mark.parametrize("writer", ["savez", "savez_compressed", "zip64", "bzip2"])
def test_equals_np_load_on_hand_made_files(tmp_path, writer):
    path = tmp_path / f"{writer}.npz"
    if writer == "savez":  # stored members
        np.savez(path, **MEMBERS)
    elif writer == "savez_compressed":
        np.savez_compressed(path, **MEMBERS)
    else:  # zip64 extra fields in every header (as hoi synth writes); bzip2: zipfile reads it
        method = zipfile.ZIP_DEFLATED if writer == "zip64" else zipfile.ZIP_BZIP2
        with zipfile.ZipFile(path, "w", compression=method, allowZip64=True) as zf:
            for k, v in MEMBERS.items():
                with zf.open(f"{k}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, v, allow_pickle=True)
    methods = {i.compress_type for i in zipfile.ZipFile(path).infolist()}
    assert methods == {{"savez": zipfile.ZIP_STORED, "bzip2": zipfile.ZIP_BZIP2}.get(writer, zipfile.ZIP_DEFLATED)}
    _assert_same(_np_load(path), load_npz(path))
    with zipfile.ZipFile(path) as zf, open(path, "rb", buffering=0) as fh:  # the one-call path read them
        fast = [_inflate_member(fh, info) is not None for info in zf.infolist()]
    assert all(fast) if writer != "bzip2" else not any(fast)


def test_equals_np_load_on_the_projects_grab_files(grab_root):
    files = sorted((grab_root / "grab").glob("s*/*.npz"))
    assert len(files) >= 4
    for f in files:
        got = load_npz(f, GRAB_LIMITS)
        _assert_same(_np_load(f), got, f.name)
        with zipfile.ZipFile(f) as zf, open(f, "rb", buffering=0) as fh:
            assert all(_inflate_member(fh, info) is not None for info in zf.infolist()), f.name
        assert got["contact"]["object"].ndim == 2  # the large member, pickled inside a dict


def _deflated_file(tmp_path: Path) -> Path:
    path = tmp_path / "seq.npz"
    np.savez_compressed(path, n_frames=np.array(40), rhand=np.array({"pose": np.random.default_rng(0).normal(
        size=(40, 24))}, dtype=object), transl=np.random.default_rng(1).normal(size=(40, 3)))
    return path


def _flip(path: Path, member: str, at: int) -> None:
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    blob = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    blob[start + at] ^= 0x01
    path.write_bytes(bytes(blob))


@pytest.mark.parametrize("member,key", [("rhand.npy", "rhand"), ("transl.npy", "transl")])
def test_a_flipped_byte_is_a_one_line_error_naming_file_and_member(tmp_path, member, key):
    path = _deflated_file(tmp_path)
    with zipfile.ZipFile(path) as zf:
        size = zf.getinfo(member).compress_size
    _flip(path, member, size // 2)
    with pytest.raises(InputError) as err:
        load_npz(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {key}: unreadable member (") and "\n" not in msg, msg


def test_a_flipped_byte_in_a_stored_member_fails_its_crc(tmp_path):
    path = tmp_path / "stored.npz"
    np.savez(path, a=np.arange(1000.0), b=np.arange(5))
    _flip(path, "a.npy", 500)
    with pytest.raises(InputError) as err:
        load_npz(path)
    assert str(err.value) == f"{path}: a: unreadable member (Bad CRC-32 for file 'a.npy')"


def test_a_truncated_file_is_a_one_line_error(tmp_path):
    path = _deflated_file(tmp_path)
    blob = path.read_bytes()
    for cut in (len(blob) // 2, len(blob) - 30):
        path.write_bytes(blob[:cut])
        with pytest.raises(InputError) as err:
            load_npz(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: npz archive: not readable (truncated or corrupt: ") and "\n" not in msg


def test_a_member_cut_short_inside_the_archive_names_the_member(tmp_path):
    """The directory intact, one member's compressed bytes ending early (its data overwritten
    by the next member's header): the member, not the archive, is named."""
    path = tmp_path / "cut.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("a.npy", _npy(np.random.default_rng(0).normal(size=5000)))
        zf.writestr("b.npy", _npy(np.arange(3)))
    with zipfile.ZipFile(path) as zf:
        a = zf.getinfo("a.npy")
    blob = bytearray(path.read_bytes())
    data = a.header_offset + 30 + len(a.filename) + len(a.extra)
    blob[data + a.compress_size - 8:data + a.compress_size] = b"\0" * 8
    path.write_bytes(bytes(blob))
    with pytest.raises(InputError) as err:
        load_npz(path)
    assert str(err.value).startswith(f"{path}: a: unreadable member (")


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    return buf.getvalue()


class _Hostile:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_forbidden_global_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "PWNED"
    path = tmp_path / "hostile.npz"
    np.savez(path, n_frames=np.array(4), rhand=np.array(_Hostile(str(marker)), dtype=object))
    with pytest.raises(InputError) as err:
        load_npz(path, GRAB_LIMITS)
    global_name = f"{os.system.__module__}.system"
    assert str(err.value) == (f"{path}: rhand: pickled global {global_name}: refused: not an allowed class "
                              "(the file may be corrupt or hostile)")
    assert not marker.exists()


def test_a_declared_size_over_the_limit_is_refused_before_reading(tmp_path):
    path = tmp_path / "big.npz"
    np.savez_compressed(path, n_frames=np.array(2), contact=np.zeros((2, 200_000), np.int64))
    with pytest.raises(InputError) as err:
        load_npz(path, GRAB_LIMITS)
    assert str(err.value).startswith(f"{path}: contact: the zip member declares 3.2 MB uncompressed; "
                                     "a GRAB sequence of 2 frames (n_frames) holds at most")


def test_buffer_reader_reads_like_bytesio():
    rng = np.random.default_rng(3)
    blob = bytes(rng.integers(0, 256, 20_000, dtype=np.uint8)) + b"line one\nline two\n" + b"x" * 9000
    for src in (blob, bytearray(blob), memoryview(blob)):
        mine, ref = BufferReader(src, 7), io.BytesIO(blob)
        ref.seek(7)
        for op in (5, 0, 19_990, "line", "line", 100, "into50", "line", -1, 3, "line"):
            if op == "line":
                assert mine.readline() == ref.readline()
            elif op == "into50":
                a, b = bytearray(50), bytearray(50)
                assert mine.readinto(a) == ref.readinto(b) and a == b
            else:
                assert mine.read(op) == ref.read(op)
        assert mine.pos == ref.tell()


def test_loads_pickle_reads_any_buffer_at_an_offset():
    obj = {"a": np.arange(5000.0).reshape(50, 100), "b": [1, "x"]}
    for protocol in (2, 4):
        data = b"junk" + pickle.dumps(obj, protocol=protocol)
        for buf in (data, bytearray(data)):
            got = loads_pickle(buf, NUMPY_GLOBALS, offset=4)
            _assert_same(obj, got)


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr)
    return buf.getvalue()


def _zip(path: Path, members: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def test_headers_numpy_refuses_are_refused(tmp_path):
    """A negative shape and an unknown .npy version: np.load raises, and so does load_npz
    (one line naming the file and the member), whatever data follows."""
    good = _npy(np.zeros((4, 5)))
    negative = good.replace(b"(4, 5)", b"(-1, 5)").replace(b"      \n", b"     \n")
    unknown = good[:6] + bytes([9, 9]) + good[8:]
    for name, data, words in (("neg", negative, "negative shape (-1, 5)"), ("ver", unknown, "format version 9.9")):
        path = _zip(tmp_path / f"{name}.npz", {"a.npy": data})
        with pytest.raises(Exception):
            _np_load(path)
        with pytest.raises(InputError) as err:
            load_npz(path)
        assert str(err.value).startswith(f"{path}: a: ") and words in str(err.value), str(err.value)


def test_two_members_of_one_key_are_refused(tmp_path):
    path = _zip(tmp_path / "twice.npz", {"a": _npy(np.arange(3)), "a.npy": _npy(np.arange(7.0))})
    with pytest.raises(InputError, match=r"twice.npz: a: two members hold this key"):
        load_npz(path)


def test_members_the_fast_path_leaves_to_zipfile(tmp_path):
    """A data-descriptor member (written to an unseekable stream), a patched-data flag and a
    declared size deflate cannot reach are not read by the fast path; zipfile's reading (or
    refusal) is the answer."""
    arr = np.arange(1000.0)

    class Unseekable(io.RawIOBase):
        def __init__(self):
            self.buf = io.BytesIO()

        def writable(self):
            return True

        def write(self, b):
            return self.buf.write(b)

    out = Unseekable()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("a.npy", "w") as fh:
            fh.write(_npy(arr))
    path = tmp_path / "descriptor.npz"
    path.write_bytes(out.buf.getvalue())
    with zipfile.ZipFile(path) as zf:
        info = zf.infolist()[0]
        assert info.flag_bits & 0x8
    _assert_same(load_npz(path), _np_load(path))
    # the same member with a false, unreachable uncompressed size: not inflated by the fast path
    with zipfile.ZipFile(path) as zf, open(path, "rb", buffering=0) as fh:
        info = zf.infolist()[0]
        for flags, size in ((info.flag_bits | 0x20, info.file_size), (info.flag_bits, 2000 * info.compress_size),
                            (info.flag_bits, 1 << 32)):
            info.flag_bits, info.file_size = flags, size
            assert _inflate_member(fh, info) is None


def test_a_member_name_that_is_not_utf8_is_one_line(tmp_path):
    path = _zip(tmp_path / "names.npz", {"a.npy": _npy(np.arange(3))})
    raw = bytearray(path.read_bytes())
    at = raw.rfind(b"a.npy")  # the central directory's copy: flag it UTF-8 and break the name
    raw[at] = 0xFF
    cd = raw.rfind(b"PK\x01\x02")
    raw[cd + 9] |= 0x08  # general purpose flag bit 11 (0x800, in its high byte): UTF-8 names
    path.write_bytes(bytes(raw))
    with pytest.raises(InputError) as err:
        load_npz(path)
    assert str(err.value).startswith(f"{path}: npz archive: not readable"), str(err.value)


def _tricky_values() -> dict:
    """Values whose pickles hit every branch of the in-place reading: large and small arrays,
    Fortran order, big-endian, 0-d, empty, an array shared by two keys (the memo), arrays
    inside an object array, a tuple and a list, and a large byte string that is no array."""
    rng = np.random.default_rng(4)
    big = rng.normal(size=(3000, 7))  # 168 kB: read in place
    shared = rng.integers(0, 9, (40000,), dtype=np.int8)
    objects = np.empty(2, object)
    objects[0], objects[1] = rng.normal(size=(100, 100)), {"x": np.arange(5)}
    return {"big": big, "fortran": np.asfortranarray(rng.normal(size=(300, 50))),
            "big_endian": rng.normal(size=(20000,)).astype(">f8"), "small": np.arange(6.0).reshape(2, 3),
            "zero_d": np.array(3.5), "empty": np.zeros((0, 3)), "a": shared, "b": shared, "objects": objects,
            "nested": ({"t": big[:10].copy()}, [np.ones((9000, 2), np.float32)]), "raw": b"\x01" * 100_000,
            "labels": {"object": rng.integers(0, 3, (50, 3000), dtype=np.int8)}}


@pytest.mark.parametrize("protocol", [2, 3, 4])  # what numpy writes (5 names numpy._core.numeric._frombuffer)
def test_in_place_reading_gives_the_c_unpicklers_values(protocol):
    values = _tricky_values()
    if protocol == 2:  # an empty array's b"" is builtins.bytes() at protocol 2: refused by both readers
        del values["empty"]
    value = np.array(values, dtype=object)  # a 0-d object array, as np.savez pickles a dict
    data = bytearray(b"padding" + pickle.dumps(value, protocol=protocol))
    want = loads_pickle(bytes(data), NUMPY_GLOBALS, offset=7)
    got = loads_pickle(data, NUMPY_GLOBALS, offset=7, views=True)
    _assert_same(got.item(), want.item())
    d = got.item()
    assert type(d["raw"]) is bytes and d["a"] is d["b"]
    assert d["big_endian"].dtype == np.dtype("<f8") and d["fortran"].flags.f_contiguous  # swapped, as numpy does
    buf = np.frombuffer(data, np.uint8)
    if protocol >= 3:  # protocol 2 writes bytes as latin-1 text: copied, as by the C unpickler
        assert np.shares_memory(d["big"], buf) and np.shares_memory(d["labels"]["object"], buf)
        assert d["big"].flags.writeable
    assert not np.shares_memory(d["small"], buf)  # small: copied, as the C unpickler does


def test_in_place_reading_refuses_what_the_restricted_unpickler_refuses():
    class Evil:
        def __reduce__(self):
            return (os.system, ("true",))

    data = bytearray(pickle.dumps({"x": Evil()}, protocol=4))
    with pytest.raises(InputError, match=r"pickled global posix\.system: refused"):
        loads_pickle(data, NUMPY_GLOBALS, source="f.npz", views=True)
    cut = bytearray(pickle.dumps(np.zeros(20000), protocol=4))[:-1000]
    with pytest.raises(InputError, match="not a readable pickle"):
        loads_pickle(cut, NUMPY_GLOBALS, source="f.npz", views=True)


def test_a_pickle_the_in_place_reading_fails_on_gets_the_c_unpicklers_answer(monkeypatch):
    import hoidata.safe_pickle as sp

    data = bytearray(pickle.dumps({"a": np.arange(20000.0)}, protocol=4))

    def broken(self):  # an unpickler internal that changed under it
        raise AttributeError("'_Unframer' object has no attribute 'current_frame'")

    monkeypatch.setattr(sp.ViewUnpickler, "_payload", lambda self, n: broken(self))
    np.testing.assert_array_equal(loads_pickle(data, NUMPY_GLOBALS, views=True)["a"], np.arange(20000.0))
    cut = data[:-1000]
    with pytest.raises(InputError) as err:
        loads_pickle(cut, NUMPY_GLOBALS, source="f.npz", views=True)
    with pytest.raises(InputError) as want:
        loads_pickle(bytes(cut), NUMPY_GLOBALS, source="f.npz")
    assert err.value.message == want.value.message  # the C unpickler's words
