"""The fast paths prepare reads and computes with, against direct computations: the contact
labels' compiled loops, the fused nearest-point walk, the per-frame rotations, the subject template cache, the writer's
growing arrays, and the forkserver local workers start from (docs/benchmarks.md)."""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from hoidata import store as st
from hoidata.geometry import rotate_rows, to_local
from hoidata.grab import HAND_LABELS, scan_contact, touch_masks
from hoidata.nearest import ObjectIndex, delaunay_graph, walk_nearest
from pipelines.framewriter import SplitWriter


def _touch_by_sets(labels: np.ndarray) -> dict[str, np.ndarray]:
    """Per frame, is any label one of the hand's (Python sets, frame by frame)."""
    return {hand: np.array([bool(set(row.tolist()) & set(ids)) for row in labels], bool)
            for hand, ids in HAND_LABELS.items()}


@pytest.mark.parametrize("dtype", [np.int8, np.int16, np.int64, np.float32])
def test_touch_masks_equal_a_per_frame_set_test(dtype):
    rng = np.random.default_rng(3)
    labels = np.where(rng.random((60, 300)) < 0.02, rng.integers(-5, 127, (60, 300)), 0).astype(dtype)
    labels[7, 11] = 22   # a right palm label alone in its frame
    labels[8, 0] = 21    # a left palm label at the first vertex
    labels[9, -1] = 55   # the last right finger label at the last vertex
    want = _touch_by_sets(labels.astype(np.int64))
    got = touch_masks(labels)
    for hand in HAND_LABELS:
        np.testing.assert_array_equal(got[hand], want[hand])
    assert want["right"][[7, 9]].all() and want["left"][8]
    # a strided view (every 4th frame, as prepare keeps them) reads the same as its copy
    kept = labels[::4]
    for hand in HAND_LABELS:
        np.testing.assert_array_equal(touch_masks(kept)[hand], _touch_by_sets(kept.astype(np.int64))[hand])
    assert {h: m.shape for h, m in touch_masks(labels[:0]).items()} == {"left": (0,), "right": (0,)}


@pytest.mark.parametrize("dtype", [np.int8, np.uint8, np.int16, np.float64])
@pytest.mark.parametrize("step", [1, 3, 4])
def test_contact_scan_gives_min_max_and_masks_of_the_kept_frames(dtype, step):
    """The 8-labels-at-a-time scan (one-byte labels) against numpy's min/max and the
    per-frame sets, on rows whose length is no multiple of 8, with labels in the words at
    the rows' ends, rows of only zeros and rows without any zero."""
    rng = np.random.default_rng(step)
    lo_label = -5 if np.dtype(dtype).kind != "u" else 0
    labels = np.where(rng.random((41, 37)) < 0.05, rng.integers(lo_label, 120, (41, 37)), 0).astype(dtype)
    labels[0, -1] = 22        # the last byte of a row, in a word shared with the next row
    labels[step, :] = 41      # a row without any zero
    labels[2 * step, :] = 0   # a row of zeros
    for contact in (labels, labels[:, :0], labels[:0]):
        kept = contact[::step]
        masks, lo, hi = scan_contact(contact, step)
        want = _touch_by_sets(kept.astype(np.int64))
        for hand in HAND_LABELS:
            np.testing.assert_array_equal(masks[hand], want[hand])
        if kept.size:
            assert (lo, hi) == (kept.min(), kept.max()) and type(lo) is type(kept.min())
        else:
            assert (lo, hi) == (None, None)
    # all labels non-zero: the range is that of the labels, not 0
    assert scan_contact(np.full((3, 9), 7, dtype))[1:] == (7, 7)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_fused_walk_is_to_local_walk_rotate_rows_bit_for_bit(dtype):
    """:meth:`ObjectIndex.nearest_offsets` (one compiled pass) against the three steps it
    fuses, and the KD-tree path (no triangulation) against it."""
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(1500, 3))
    pts *= 0.05 / np.linalg.norm(pts, axis=1, keepdims=True)  # a sphere's surface, 5 cm
    graph = delaunay_graph(pts)
    n = 60
    R = Rotation.random(n, random_state=2).as_matrix()
    t = rng.normal(size=(n, 3)) * 0.1
    hand = rng.normal(size=(200, 3)) * 0.04 + np.cumsum(rng.normal(size=(n, 1, 3)) * 0.003, axis=0)
    world = (np.einsum("nvi,nij->nvj", hand, R) + t[:, None]).astype(dtype)
    offset, index = ObjectIndex(pts, graph=graph).nearest_offsets(world, R, t)
    local = to_local(world.astype(np.float64), R, t)
    _, start = ObjectIndex(pts).tree.query(local[0], k=1)
    _, want_index = walk_nearest(pts, graph, local, start)
    want_offset = rotate_rows(pts[want_index] - local, R).astype(np.float32)
    assert offset.dtype == np.float32 and index.dtype == np.int32
    assert np.array_equal(index, want_index) and offset.tobytes() == want_offset.tobytes()
    kd = ObjectIndex(pts)
    kd.use_graph(None)
    kd_offset, kd_index = kd.nearest_offsets(world, R, t)
    assert np.array_equal(kd_index, index) and kd_offset.tobytes() == offset.tobytes()
    # and the offsets are what they say: nearest posed point minus the world point (brute force)
    posed = np.einsum("pi,nij->npj", pts, R) + t[:, None]
    d = np.linalg.norm(world.astype(np.float64)[:, :, None] - posed[:, None], axis=-1)
    np.testing.assert_array_equal(index, d.argmin(axis=2))
    np.testing.assert_allclose(offset, posed[np.arange(n)[:, None], index] - world, atol=1e-6)


def _frames(n=9, p=50, dtype=np.float64, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix().astype(dtype)
    return rng.normal(size=(n, p, 3)).astype(dtype), R, rng.normal(size=(n, 3)).astype(dtype)


def test_rotations_per_frame_equal_matrix_products():
    x, R, t = _frames()
    want_local = np.stack([(x[f] - t[f]) @ R[f].T for f in range(len(x))])
    np.testing.assert_allclose(to_local(x, R, t), want_local, rtol=0, atol=1e-14)
    want_rot = np.stack([x[f] @ R[f] for f in range(len(x))])
    np.testing.assert_allclose(rotate_rows(x, R), want_rot, rtol=0, atol=1e-14)
    x32, R32, t32 = _frames(dtype=np.float32)
    assert to_local(x32, R32, t32).dtype == np.float32 and rotate_rows(x32, R32).dtype == np.float32


@pytest.mark.parametrize("n,p", [(1, 1), (3, 778), (40, 16)])
def test_rotations_sum_as_einsum_did(n, p):
    """Stores prepared before these functions replaced einsum keep their bytes: for C-ordered
    float64 (what prepare passes) the sums are those of numpy's einsum, bit for bit."""
    x, R, t = _frames(n, p, seed=n + p)
    assert np.array_equal(to_local(x, R, t), np.einsum("npj,nij->npi", x - t[:, None, :], R))
    assert np.array_equal(rotate_rows(x, R), np.einsum("nvi,nij->nvj", x, R))


def test_a_changed_template_file_is_read_again(tmp_path):
    import trimesh

    from hoidata.grab_plan import _template

    verts = np.random.default_rng(0).normal(size=(778, 3)) * 0.05
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    path = tmp_path / "s1_rhand.ply"
    trimesh.Trimesh(verts, faces, process=False).export(path)
    first = _template(str(path), "rhand.vtemp")
    np.testing.assert_allclose(first, verts, atol=1e-6)
    assert _template(str(path), "rhand.vtemp") is first  # read once
    trimesh.Trimesh(verts + 1.0, np.vstack([faces, [[4, 5, 6]]]), process=False).export(path)
    np.testing.assert_allclose(_template(str(path), "rhand.vtemp"), verts + 1.0, atol=1e-6)


def test_writer_grows_by_doubling_and_ends_exact(tmp_path):
    """Many small flushes: a few resizes, never short of what is flushed, and at the end the
    files zarr writes for the whole data at once."""
    specs = {k: st.FRAME_SPECS[k] for k in ("hand/verts", "frame/is_left", "features/closest_index")}
    rng = np.random.default_rng(1)
    n = 1000
    data = {"hand/verts": rng.normal(size=(n, 778, 3)).astype(np.float32),
            "frame/is_left": np.arange(n) >= 700,  # the first chunks all False: not stored
            "features/closest_index": rng.integers(0, 8000, (n, 778)).astype(np.int32)}
    small = zarr.open_group(tmp_path / "small.zarr", mode="w")
    w = SplitWriter(small, specs, 8)
    shapes = []
    for a in range(0, n, 37):
        w.append({k: v[a:a + 37] for k, v in data.items()})
        w.flush()
        shapes.append(small["hand/verts"].shape[0])
    assert len(set(shapes)) <= 4 and max(shapes) >= w.flushed  # a few resizes, never short
    w.flush(final=True)
    once = zarr.open_group(tmp_path / "once.zarr", mode="w")  # zarr's own write of the whole data
    for k, spec in specs.items():
        st.create_frame_array(once, k, spec, n, 8)[:] = data[k]
    for k in specs:
        assert small[k].shape == once[k].shape == (n,) + specs[k].tail
        np.testing.assert_array_equal(small[k][:], data[k])
        a, b = (sorted(p.relative_to(g / k).as_posix() for p in (g / k).rglob("*") if p.is_file())
                for g in (tmp_path / "small.zarr", tmp_path / "once.zarr"))
        assert a == b
        for rel in a:
            assert (tmp_path / "small.zarr" / k / rel).read_bytes() == (tmp_path / "once.zarr" / k / rel).read_bytes()


def _worker_facts() -> dict:
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return {"ppid": os.getppid(), "torch": "torch" in sys.modules, "smplx": "smplx" in sys.modules,
            "arena": os.environ.get("MALLOC_ARENA_MAX"), "omp": os.environ.get("OMP_NUM_THREADS"),
            "sigint_blocked": signal.SIGINT in blocked}


def test_local_workers_fork_from_a_server_that_imported_the_stack(monkeypatch):
    from multiprocessing import forkserver

    from pipelines.runner import dask_client, prestart_workers

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = forkserver._forkserver._forkserver_pid
    prestart_workers(0, None)  # no cluster will run: nothing is started for it
    assert forkserver._forkserver._forkserver_pid == before
    prestart_workers(2, None)
    assert "OMP_NUM_THREADS" not in os.environ  # the workers' environment is not left here
    server = forkserver._forkserver._forkserver_pid
    assert server is not None and os.waitpid(server, os.WNOHANG) == (0, 0)  # running
    with dask_client(2, None) as client:
        facts = list(client.run(_worker_facts).values())
    assert len(facts) == 2
    for f in facts:
        assert f == {"ppid": server, "torch": True, "smplx": True, "arena": "1", "omp": "1",
                     "sigint_blocked": True}, f


def _files(folder) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_chunk_files_are_the_files_zarr_writes(tmp_path):
    """SplitWriter writes whole chunks itself (ChunkFiles): every file, the padded last chunk
    and the all-fill chunks zarr leaves out included, equals what zarr writes for the data."""
    from pipelines.framewriter import ChunkFiles

    names = ("hand/verts", "frame/is_left", "features/closest_index", "hand/params/hand_pose", "object/rotation")
    specs = {k: st.FRAME_SPECS[k] for k in names}
    rng = np.random.default_rng(2)
    n = 8 * 5 + 3  # five whole chunks of 8 and a last one of 3
    data = {"hand/verts": rng.normal(size=(n, 778, 3)).astype(np.float32),
            "frame/is_left": np.arange(n) >= 20,
            "features/closest_index": rng.integers(0, 8000, (n, 778)).astype(np.int32),
            "hand/params/hand_pose": rng.normal(size=(n, 24)),
            "object/rotation": rng.normal(size=(n, 3, 3)).astype(np.float32)}
    data["hand/verts"][8:16] = np.nan  # a chunk of fill values: not stored
    data["features/closest_index"][16:24] = -1
    mine = zarr.open_group(tmp_path / "mine.zarr", mode="w")
    w = SplitWriter(mine, specs, 8)
    assert all(isinstance(w._files[k], ChunkFiles) for k in names)
    w.append(data)
    w.flush()
    w.flush(final=True)
    theirs = zarr.open_group(tmp_path / "zarr.zarr", mode="w")
    for k, spec in specs.items():
        st.create_frame_array(theirs, k, spec, n, 8)[:] = data[k]
    for k in names:
        a, b = _files(tmp_path / "mine.zarr" / k), _files(tmp_path / "zarr.zarr" / k)
        assert sorted(a) == sorted(b), k
        assert a == b, k
    assert "c/1/0/0" not in _files(tmp_path / "mine.zarr" / "hand/verts")
    assert "c/0" not in _files(tmp_path / "mine.zarr" / "frame/is_left")
    # a chunk that is now all fill value loses the file an earlier write left there
    cf = ChunkFiles.of(mine["hand/verts"])
    cf.write(0, np.full((8, 778, 3), np.nan, np.float32))
    assert "c/0/0/0" not in _files(tmp_path / "mine.zarr" / "hand/verts")
    assert not any(p.name.endswith(".partial") for p in (tmp_path / "mine.zarr").rglob("*"))
    # not a local store, or not the store's layout: zarr writes
    assert ChunkFiles.of(zarr.open_group("memory://cf.zarr", mode="w").create_array("x", shape=(4,), dtype="f4")) is None


def test_a_failed_cluster_start_waits_for_one_triangulation_only(grab_root, mano_dir, tmp_path, monkeypatch):
    """The objects' triangulations start in a thread while the cluster starts; when the start
    fails (or Ctrl-C), the command ends after the one running, not after all of them."""
    import threading
    import time

    import pipelines.prepare as pp

    started, gate = [], threading.Event()

    def triangulate(points, span="triangulation"):
        started.append(span)
        gate.wait(5)  # the first one runs until the cluster start has failed
        return None

    def no_cluster(workers, scheduler):
        raise RuntimeError("no cluster here")

    monkeypatch.setattr(pp, "_triangulate", triangulate)
    monkeypatch.setattr(pp, "dask_client", no_cluster)
    timer = threading.Timer(0.5, gate.set)
    timer.start()
    with pytest.raises(RuntimeError, match="no cluster here"):
        pp.prepare_grab(grab_root, mano_dir, tmp_path / "s.zarr", workers=2)
    timer.cancel()
    objects = {p.name.split("_", 1)[0] for p in (grab_root / "grab").glob("s*/*.npz")}
    assert len(objects) >= 3 and started == ["triangulation (client)"]


@pytest.mark.parametrize("bad,where,message", [
    (-1, "kept", "labels outside 0..1023 (min -1, max 55)"),
    (2000, "kept", "labels outside 0..1023 (min 0, max 2000)"),
    (-1, "skipped", None),  # a frame downsampling leaves out is not read as a label
])
def test_contact_labels_outside_grabs_range_are_refused_on_the_kept_frames(grab_root, tmp_path, bad, where,
                                                                            message):
    import shutil

    from hoidata.errors import InputError
    from hoidata.grab import GrabRoot, load_npz, read_grab_sequence
    from hoidata.synth.files import write_npz

    src = sorted((grab_root / "grab").glob("s*/*.npz"))[0]
    root = tmp_path / "root"
    shutil.copytree(grab_root / "tools", root / "tools")
    d = load_npz(src)
    contact = np.array(d["contact"]["object"], np.int16 if bad > 127 else np.int8)
    contact[0, 3] = 55
    contact[4 if where == "kept" else 5, 7] = bad
    d["contact"] = {**d["contact"], "object": contact}
    out = root / "grab" / src.parent.name / src.name
    out.parent.mkdir(parents=True)
    write_npz(out, d)
    groot = GrabRoot(root, root, "root")
    if message is None:
        assert read_grab_sequence(out, groot, step=4).touches["right"][0]
        return
    with pytest.raises(InputError) as err:
        read_grab_sequence(out, groot, step=4)
    assert err.value.field == "contact.object" and message in err.value.message


def test_the_compiled_loops_load_from_numba_cache_in_a_new_process():
    """prepare's loops are compiled once and then loaded from numba's on-disk cache: a kernel
    that recompiles in every process costs each worker server seconds and writes a cache
    entry each time (a growing index file: a file-size limit then kills the server)."""
    import subprocess

    code = ("import sys; sys.path.insert(0, %r)\n"
            "from pipelines.prepare import warm_up\n"
            "from hoidata import nearest, grab\n"
            "warm_up()\n"
            "ks = [nearest._walk_kernel(), nearest._walk_offsets_kernel(), grab._scan_kernel()]\n"
            "print(sum(sum(k.stats.cache_misses.values()) for k in ks))\n") % os.getcwd()
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           cwd=os.getcwd()).stdout.split()[-1] for _ in range(2)]
    assert runs[1] == "0", runs  # the second process compiled nothing
