"""Resource limits and unclear errors: inputs that asked for more memory
than a GRAB file or a checkpoint can hold, and errors that named no file, field or array.

Every case exits non-zero with one ``error: ...`` line naming the file (or option) and the field
or array, no traceback, and leaves the inputs' bytes as they were (sha256 of every file). The
memory cases run in a fresh process whose peak RSS (``VmHWM``) must stay far below what the
old code allocated (6 GB for the zip bomb, ~17 GB for d_model 16384). Prepare cases run with the
default worker count (a local dask cluster) unless they say ``--workers 0``.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli import cli
from relharness import ROOT, assert_same_arrays, error_lines, hash_tree, record_guard

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import make_bad_corpus as corpus  # noqa: E402

pytestmark = pytest.mark.slow

PREP = ["--quiet", "--points", "200", "--window", "10", "--stride", "5"]
FIRST = "grab/s1/camera_takepicture_1.npz"
MESH = "tools/object_meshes/contact_meshes/camera.ply"


def _guard(case: str, what: str, command: str, message: str, kept: str) -> None:
    record_guard(case, group="limits and messages", what=what, command=command, message=message, kept=kept)


def _one_line(stderr: str, *names: str) -> str:
    """The ``error:`` line of a refused command (on a dask cluster too: nothing else on stderr),
    checked to name each of ``names``."""
    assert "Traceback" not in stderr, stderr
    lines = error_lines(stderr)
    assert len(lines) == 1, f"expected one stderr line, got:\n{stderr}"
    line = lines[0]
    assert line.startswith("error: "), line
    for n in names:
        assert n in line, f"{n!r} not named in: {line}"
    return line


def _cli(argv: list) -> tuple[int, str]:
    r = CliRunner().invoke(cli, [str(a) for a in argv])
    return r.exit_code, r.stderr


def _refused(argv: list, tmp: Path, *names: str) -> str:
    code, err = _cli(argv)
    assert code not in (0, None), f"accepted: hoi {' '.join(map(str, argv))}"
    return _one_line(err, *names).replace(str(tmp), "<tmp>")


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    """A 2-sequence, 240-frame synthetic GRAB root (read-only here: cases copy it)."""
    from pipelines.synth import synth_grab

    root = tmp_path_factory.mktemp("limits") / "root"
    synth_grab(root, subjects=1, sequences_per_subject=2, frames=240, seed=0)
    return root


def _copy_root(tiny_root: Path, dst: Path) -> Path:
    shutil.copytree(tiny_root, dst, copy_function=os.link)  # files are replaced, never written through
    return dst


def _replace(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


@pytest.fixture(scope="module")
def store_copy(ref_perturb, tmp_path_factory) -> Path:
    """A copy of the suite's perturbed store (the refused commands here must leave it alone)."""
    dst = tmp_path_factory.mktemp("limits-store") / "store.zarr"
    shutil.copytree(ref_perturb.pstore, dst)
    return dst


# --------------------------------------------------------------------------- memory


def _tiny_checkpoint(path: Path, **config) -> None:
    """A checkpoint with tiny HST-Net weights whose model_config says ``config`` (no training)."""
    import torch

    from hstnet.registry import build_model

    template = torch.tensor(np.random.default_rng(0).normal(0, 0.03, (778, 3)), dtype=torch.float32)
    model, cfg = build_model("hstnet", {"preset": "tiny", "feature_dim": 3, "window": 30}, template)
    torch.save({"model_name": "hstnet", "model_config": {**cfg, **config}, "model": model.state_dict(),
                "template": template, "train_config": {"anchor": "closest-vertex"}}, path)


_PEAK = """
import json, resource, sys
sys.path.insert(0, {root!r})
from cli import cli
out = []
for argv in json.loads(sys.argv[1]):
    try:
        code = cli.main(args=argv, prog_name="hoi", standalone_mode=False) or 0  # ctx.exit(n) returns n
    except SystemExit as e:
        code = e.code
    except BaseException as e:  # what standalone_mode=False lets through: the test reports it
        code = repr(e)
    out.append(code)
# VmHWM: this process's own peak (ru_maxrss is kept across fork and exec, so it would report
# the pytest parent's peak whenever that was larger)
try:
    hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM:"))
except (OSError, StopIteration):
    hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({{"codes": out, "maxrss_mb": hwm / 1024}}))
"""


def test_zip_bomb_and_huge_checkpoint_stay_small(tiny_root, store_copy, tmp_path):
    """A 6 MB npz member that inflates to 6 GB, and a checkpoint whose model_config asks for a
    ~17 GB model: both refused with their file and field named, in a process that never grows
    past 1.5 GB (the stack itself takes ~0.5 GB)."""
    root = _copy_root(tiny_root, tmp_path / "root")
    corpus.zip_bomb(root / FIRST)
    assert (root / FIRST).stat().st_size < 8e6
    ck = tmp_path / "huge.ckpt"
    _tiny_checkpoint(ck, d_model=16384)
    before = hash_tree(root), hash_tree(store_copy)
    runs = [["prepare", "grab", str(root), "--mano", str(root / "mano"), "--out", str(tmp_path / "o.zarr"),
             "--workers", "0"] + PREP,
            ["refine", str(store_copy), "--checkpoint", str(ck), "--view", "clean", "--split", "test",
             "--name", "huge", "--no-post-opt", "--quiet"]]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-c", _PEAK.format(root=str(ROOT)), json.dumps(runs)], capture_output=True,
                       text=True, env=env, cwd=str(ROOT), timeout=300)
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["codes"] == [2, 2], (res, p.stderr[-3000:])
    lines = error_lines(p.stderr)
    assert len(lines) == 2 and "Traceback" not in p.stderr, p.stderr
    bomb, huge = lines
    assert bomb.startswith(f"error: {root / FIRST}: contact: the zip member declares 6,000.0 MB"), bomb
    assert "refused before reading" in bomb
    assert huge.startswith(f"error: {ck}: field 'model_config' does not fit the weights in field 'model'"), huge
    assert res["maxrss_mb"] < 1500, f"peak RSS {res['maxrss_mb']:.0f} MB"
    assert (hash_tree(root), hash_tree(store_copy)) == before
    _guard("zip-bomb-memory", "GRAB npz member of 6 MB that inflates to 6 GB", "hoi prepare grab ROOT ... --workers 0",
           bomb.replace(str(tmp_path), "<tmp>"), "inputs' sha256; peak RSS of the process < 1.5 GB")
    _guard("ckpt-d-model-16384", "checkpoint model_config d_model 16384 over tiny weights (a ~17 GB model)",
           "hoi refine STORE --checkpoint CK --view clean --no-post-opt", huge.replace(str(tmp_path), "<tmp>"),
           "store and checkpoint sha256; peak RSS < 1.5 GB")


def test_zip_bomb_default_workers(fork, tiny_root, tmp_path):
    """The same bomb under a local dask cluster: refused in the worker that reads it, the file and
    the member named; and --skip-bad skips it (the other sequence is prepared)."""
    root = _copy_root(tiny_root, tmp_path / "root")
    corpus.zip_bomb(root / FIRST)
    before = hash_tree(root)
    argv = ["prepare", "grab", root, "--mano", root / "mano", "--out", tmp_path / "o.zarr"] + PREP
    run = fork.run(argv)
    assert run.rc not in (0, None), run.stdout
    line = _one_line(run.stderr, f"{root / FIRST}: contact: the zip member declares")
    ok = fork.ok(argv + ["--skip-bad", "--overwrite"])
    assert f"skipped: {root / FIRST}" in ok.stdout, ok.stdout
    assert hash_tree(root) == before
    _guard("zip-bomb-dask", "the zip bomb, default workers (local dask cluster)", "hoi prepare grab ROOT ...",
           line.replace(str(tmp_path), "<tmp>"), "inputs' sha256; --skip-bad skips and lists it")


# --------------------------------------------------------------------------- GRAB root and meshes


def test_subject_symlink_loop(tiny_root, tmp_path):
    root = _copy_root(tiny_root, tmp_path / "root")
    (root / "grab" / "s2").symlink_to("s2")
    before = hash_tree(root)
    line = _refused(["prepare", "grab", root, "--mano", root / "mano", "--out", tmp_path / "o.zarr", "--workers", "0"]
                    + PREP, tmp_path, f"{root / 'grab' / 's2'}: a symbolic link loop")
    assert hash_tree(root) == before and not (tmp_path / "o.zarr").exists()
    _guard("grab-subject-symlink-loop", "GRAB subject folder s2 is a link to itself",
           "hoi prepare grab ROOT ... --workers 0", line, "inputs' sha256; no store begun")


def _flat_mesh(path: Path) -> None:
    import trimesh

    from hoidata.synth.grab import write_ply

    m = trimesh.load(path, process=False)
    v, f = np.zeros_like(np.asarray(m.vertices)) + 0.1, np.asarray(m.faces)
    path.unlink()
    write_ply(path, v, f)


def _huge_mesh(path: Path) -> None:
    """An ASCII PLY with double vertices 1e200 times the object's: finite in float64, inf in float32."""
    import trimesh

    m = trimesh.load(path, process=False)
    v, f = np.asarray(m.vertices, np.float64) * 1e200, np.asarray(m.faces)
    path.unlink()
    with open(path, "w") as fh:
        fh.write(f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty double x\nproperty double y\n"
                 f"property double z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
        np.savetxt(fh, v, fmt="%.17g")
        np.savetxt(fh, np.c_[np.full(len(f), 3), f], fmt="%d")


def test_object_mesh_zero_area_default_workers(fork, tiny_root, tmp_path):
    root = _copy_root(tiny_root, tmp_path / "root")
    _flat_mesh(root / MESH)
    before = hash_tree(root)
    run = fork.run(["prepare", "grab", root, "--mano", root / "mano", "--out", tmp_path / "o.zarr"] + PREP)
    assert run.rc not in (0, None), run.stdout
    line = _one_line(run.stderr, f"{root / MESH}: object mesh: zero surface area")
    assert hash_tree(root) == before
    _guard("grab-mesh-zero-area", "contact mesh whose triangles all have zero area", "hoi prepare grab ROOT ...",
           line.replace(str(tmp_path), "<tmp>"), "inputs' sha256")


def test_object_mesh_beyond_float32(tiny_root, tmp_path):
    root = _copy_root(tiny_root, tmp_path / "root")
    _huge_mesh(root / MESH)
    before = hash_tree(root)
    line = _refused(["prepare", "grab", root, "--mano", root / "mano", "--out", tmp_path / "o.zarr", "--workers", "0"]
                    + PREP, tmp_path, f"{root / MESH}: object mesh: a vertex coordinate of")
    assert hash_tree(root) == before
    _guard("grab-mesh-huge", "contact mesh vertices of 1e200 m (inf in the float32 store: 'x' must be finite)",
           "hoi prepare grab ROOT ... --workers 0", line, "inputs' sha256")


# --------------------------------------------------------------------------- disk full


def _limit_fsize(nbytes: int):
    def pre():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return pre


def test_file_too_large_then_resume(fork, tiny_root, tmp_path):
    """A write past the file-size limit (EFBIG, what a full disk gives as ENOSPC) under a local
    dask cluster: one line naming the store and saying --resume continues; after it, --resume
    without the limit writes the arrays an uninterrupted run writes."""
    root = tiny_root
    out = tmp_path / "o.zarr"
    argv = ["prepare", "grab", str(root), "--mano", str(root / "mano"), "--out", str(out)] + PREP
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "cli"] + argv, capture_output=True, text=True, env=env, cwd=str(ROOT),
                       preexec_fn=_limit_fsize(100 * 1024), timeout=300)
    assert p.returncode == 1, (p.returncode, p.stderr[-3000:])
    line = _one_line(p.stderr, f"error: {out}: write failed: file too large", "rerun with --resume to continue")
    assert "IOLoop" not in p.stderr and "internal error" not in p.stderr, p.stderr
    fork.ok(argv + ["--resume", "--workers", "0"])
    ref = tmp_path / "ref.zarr"
    fork.ok(argv[:5] + ["--out", ref, "--workers", "0"] + PREP)
    assert_same_arrays(out, ref)
    _guard("efbig-prepare", "a store write past the file-size limit (ulimit -f 100; EFBIG)",
           "hoi prepare grab ROOT --out S ...", line.replace(str(tmp_path), "<tmp>"),
           "--resume without the limit: arrays equal to an uninterrupted run's")


# --------------------------------------------------------------------------- damaged store, logs


def test_undecodable_chunk_named(store_copy, tmp_path):
    """A chunk whose blosc frame is damaged in the middle (its size still matches its header),
    read by features: the store, the array, the chunk and its frames named, not a bare 'blosc
    decompression: -1'."""
    s = tmp_path / "s.zarr"
    shutil.copytree(store_copy, s)
    chunk = s / "train/hand/verts/c/0/0/0"  # frames 0-31
    data = bytearray(chunk.read_bytes())
    for i in range(40, min(len(data), 2000)):
        data[i] ^= 0x5A
    _replace(chunk, bytes(data))
    before = hash_tree(s)
    line = _refused(["features", s, "--view", "clean", "--anchor", "object-center", "--quiet"], tmp_path,
                    f"{s}: train/hand/verts: chunk c/0/0/0 (frames 0-31): unreadable", "hoi validate")
    after = hash_tree(s)
    assert {k: after.get(k) for k in before} == before
    _guard("blosc-chunk-features", "a chunk of train/hand/verts with flipped bytes (blosc -1)",
           "hoi features STORE --view clean --anchor object-center", line, "every file of the store")


def test_damaged_run_log(ref_perturb, tmp_path):
    """log.jsonl with a damaged line: train --resume and plot RUN name the file and the line
    (a torn last line, what a kill leaves, is still read past)."""
    run = tmp_path / "run"
    train = ["train", ref_perturb.pstore, "--view", "perturbed/balanced", "--out", run, "--preset", "tiny",
             "--batch-size", "2", "--val-every", "1", "--log-every", "1", "--quiet"]
    code, err = _cli(train + ["--steps", "2"])
    assert code == 0, err
    log = run / "log.jsonl"
    lines = log.read_text().splitlines()
    assert len(lines) >= 3
    lines[1] = '{"step": 1, "epoch": 0, "loss": 0.'  # a line cut in the middle, with lines after it
    _replace(log, ("\n".join(lines) + "\n").encode())
    before = hash_tree(run)
    resume = _refused(train + ["--steps", "3", "--resume"], tmp_path, f"{log}: line 2: not JSON")
    assert hash_tree(run) == before
    plot = _refused(["plot", run, "--out", tmp_path / "c.png"], tmp_path, f"{log}: line 2: not JSON")
    assert not (tmp_path / "c.png").exists()
    _replace(log, ("\n".join(lines[:1] + lines[2:]) + "\n" + lines[1]).encode())  # now only the last line is torn
    code, err = _cli(["plot", run, "--out", tmp_path / "c.png"])
    assert code == 0, err
    _guard("log-damaged-resume", "RUN/log.jsonl line 2 cut in half", "hoi train STORE --out RUN ... --resume", resume,
           "every file of the run")
    _guard("log-damaged-plot", "RUN/log.jsonl line 2 cut in half (a torn last line is read past)",
           "hoi plot RUN --out c.png", plot, "no PNG written")


# --------------------------------------------------------------------------- view names


VIEW_CASES = [
    ("name-slash-baseline", "baseline --name a/b (a name of two path components)",
     ["baseline", "{s}", "--view", "perturbed/balanced", "--method", "gaussian", "--name", "a/b", "--quiet"],
     "--name 'a/b'"),
    ("name-dotdot-refine", "refine --name ../x", ["refine", "{s}", "--checkpoint", "{s}/none.pt", "--name", "../x",
                                                  "--quiet"], "--name '../x'"),
    ("name-empty-perturb", "perturb --name '' (empty)", ["perturb", "{s}", "--mode", "pose", "--name", "",
                                                         "--workers", "0", "--quiet"], "--name ''"),
    ("view-dotdot-eval", "eval --view predictions/../../x", ["eval", "{s}", "--view", "predictions/../../x",
                                                             "--quiet"], "view 'predictions/../../x': name '../../x'"),
    ("view-dotdot-features", "features --view perturbed/../balanced",
     ["features", "{s}", "--view", "perturbed/../balanced", "--quiet"], "view 'perturbed/../balanced'"),
]


@pytest.mark.parametrize("case,what,argv,named", VIEW_CASES, ids=[c[0] for c in VIEW_CASES])
def test_view_names_one_component(store_copy, case, what, argv, named):
    """Every --name and --view is one path component: refused in one line before the store is
    touched (``a/b`` used to be written, then read back as an incomplete view)."""
    before = hash_tree(store_copy)
    line = _refused([a.replace("{s}", str(store_copy)) for a in argv], store_copy.parent, named,
                    "a view name is one path component")
    assert hash_tree(store_copy) == before
    _guard(case, what, "hoi " + " ".join(a.replace("{s}", "STORE") for a in argv),
           line.replace("<tmp>/store.zarr", "STORE"), "every file of the store")
