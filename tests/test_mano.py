"""MANO loading without chumpy, and the forward against independent computations."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse

from hoidata.errors import InputError
from hoidata.mano import TIP_VERTEX_IDS, ManoLayer, find_mano_file, joints_from_verts, load_mano
from hoidata.synth.hand_model import build_hand_arrays
from hoidata.synth.mano_file import dumps_mano, write_mano_pkl


@pytest.fixture(scope="module")
def arrays():
    return build_hand_arrays("right", seed=0)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, arrays):
    d = tmp_path_factory.mktemp("mano")
    write_mano_pkl(arrays, d / "MANO_RIGHT.pkl")
    write_mano_pkl(build_hand_arrays("left", seed=0), d / "MANO_LEFT.pkl")
    return d


def test_loads_with_chumpy_unimportable(model_dir, arrays):
    # a fresh interpreter where `import chumpy` raises: the loader must still read the file
    code = textwrap.dedent(f"""
        import sys
        sys.modules['chumpy'] = None
        try:
            import chumpy
            raise SystemExit('chumpy importable')
        except ImportError:
            pass
        from hoidata.mano import load_mano
        m = load_mano({str(model_dir)!r}, 'right')
        print(m.arrays['shapedirs'].shape, type(m.arrays['J_regressor']).__name__)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert "(778, 3, 10) csc_matrix" in out.stdout


def test_file_is_pickled_like_the_official_one(model_dir):
    import pickletools

    data = (model_dir / "MANO_RIGHT.pkl").read_bytes()
    ops = list(pickletools.genops(data))
    assert ops[0][0].name == "PROTO" and ops[0][1] == 2
    globals_ = {arg for op, arg, _ in ops if op.name == "GLOBAL"}
    assert {"chumpy.ch Ch", "chumpy.reordering Select", "scipy.sparse.csc csc_matrix",
            "numpy.core.multiarray _reconstruct"} <= globals_
    assert "__builtin__ set" in globals_


def test_arrays_roundtrip(model_dir, arrays):
    m = load_mano(model_dir, "right")
    assert np.array_equal(m.arrays["shapedirs"], arrays["shapedirs"])
    assert np.array_equal(m.arrays["v_template"], arrays["v_template"])
    assert abs(m.arrays["J_regressor"] - scipy.sparse.csc_matrix(arrays["J_regressor"])).max() == 0
    assert len(m.sha256) == 64


def test_a_model_file_is_read_and_hashed_once_until_it_changes(tmp_path, arrays, monkeypatch):
    """load_mano and resolve_mano (called once per Store a command opens) read and hash an
    unchanged file once; each call gets its own arrays; a changed file is read again."""
    import hashlib
    import types

    import hoidata.mano as mano_mod
    from hoidata.mano import resolve_mano

    p = tmp_path / "MANO_RIGHT.pkl"
    write_mano_pkl(arrays, p)
    hashed = []
    real_sha256 = hashlib.sha256

    def counting_sha256(*args):
        hashed.append(1)
        return real_sha256(*args)

    monkeypatch.setattr("hoidata.safe_pickle.hashlib.sha256", counting_sha256)
    first = load_mano(p)
    assert len(hashed) == 1 and first.sha256 == real_sha256(p.read_bytes()).hexdigest()
    group = types.SimpleNamespace(attrs={"hoi": {"mano": {"right": first.sha256}, "mano_paths": {"right": str(p)}}})
    for _ in range(8):
        assert resolve_mano(group, None, "x.zarr") == {"right": str(p)}
    again = load_mano(tmp_path, "right")
    assert len(hashed) == 1 and again.sha256 == first.sha256 and again.path == str(p)
    again.arrays["v_template"][:] = 0  # a caller's arrays are its own
    assert np.array_equal(load_mano(p).arrays["v_template"], arrays["v_template"])
    other = dict(arrays, v_template=arrays["v_template"] + 0.001)
    write_mano_pkl(other, p)
    st = p.stat()
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a later mtime even on a coarse clock
    changed = load_mano(p)
    assert len(hashed) == 2 and changed.sha256 == real_sha256(p.read_bytes()).hexdigest() != first.sha256
    assert np.array_equal(changed.arrays["v_template"], other["v_template"])
    assert mano_mod.load_mano(p).sha256 == changed.sha256 and len(hashed) == 2


def test_path_forms(model_dir, tmp_path):
    assert find_mano_file(model_dir, "left").name == "MANO_LEFT.pkl"
    assert find_mano_file(model_dir / "MANO_RIGHT.pkl").name == "MANO_RIGHT.pkl"
    (tmp_path / "mano").mkdir()
    (tmp_path / "mano" / "MANO_RIGHT.pkl").write_bytes((model_dir / "MANO_RIGHT.pkl").read_bytes())
    assert load_mano(tmp_path, "right").sha256 == load_mano(model_dir, "right").sha256
    with pytest.raises(InputError, match="MANO_LEFT.pkl"):
        load_mano(tmp_path, "left")


def test_zero_pose_gives_template_plus_translation(model_dir, arrays):
    layer = ManoLayer(load_mano(model_dir, "right"))
    rng = np.random.default_rng(1)
    tmpl = arrays["v_template"] * 1.05 + rng.normal(scale=1e-3, size=(778, 3))
    tr = rng.normal(size=(5, 3))
    v, j = layer(np.zeros((5, 3)), np.zeros((5, 24)), tr, v_template=tmpl)
    assert v.shape == (5, 778, 3) and j.shape == (5, 21, 3)
    np.testing.assert_allclose(v, tmpl[None] + tr[:, None], atol=2e-6)
    # joints 0..15 = the regressor applied to the template; 16..20 = the tip vertices
    J = scipy.sparse.csc_matrix(arrays["J_regressor"]) @ tmpl
    np.testing.assert_allclose(j[:, :16], J[None] + tr[:, None], atol=2e-6)
    np.testing.assert_allclose(j[:, 16:], v[:, list(TIP_VERTEX_IDS)], atol=0)


def test_joints_from_verts_numpy_and_torch(model_dir, arrays):
    """The one joint regression (16 regressed + 5 tips): the sparse regressor applied frame by
    frame, for numpy arrays and torch tensors, any leading shape; torch keeps the gradient.
    Unposed, it equals the layer's own (kinematic) joints."""
    import torch

    layer = ManoLayer(load_mano(model_dir, "right"))
    rng = np.random.default_rng(4)
    n = 12
    v, j = layer(rng.normal(scale=0.5, size=(n, 3)), rng.normal(size=(n, 24)), rng.normal(size=(n, 3)))
    sparse = scipy.sparse.csc_matrix(arrays["J_regressor"])
    reg = np.asarray(sparse.todense(), np.float32)
    got = joints_from_verts(v, reg)
    assert isinstance(got, np.ndarray) and got.shape == (n, 21, 3) and got.dtype == np.float32
    ref = np.stack([sparse @ v[i].astype(np.float64) for i in range(n)])  # independent: scipy, per frame
    np.testing.assert_allclose(got[:, :16], ref, atol=2e-6)
    np.testing.assert_array_equal(got[:, 16:], v[:, list(TIP_VERTEX_IDS)])
    np.testing.assert_array_equal(got[:, 16:], j[:, 16:])  # the layer's tips: the same vertices
    # at zero pose the kinematic joints are the regressed ones
    v0, j0 = layer(np.zeros((2, 3)), np.zeros((2, 24)), rng.normal(size=(2, 3)))
    np.testing.assert_allclose(joints_from_verts(v0, reg), j0, atol=2e-6)
    # leading dims (B, T) and a single hand
    assert joints_from_verts(v.reshape(3, 4, 778, 3), reg).shape == (3, 4, 21, 3)
    np.testing.assert_allclose(joints_from_verts(v.reshape(3, 4, 778, 3), reg).reshape(n, 21, 3), got, atol=1e-7)
    np.testing.assert_allclose(joints_from_verts(v[5], reg), got[5], atol=1e-7)
    # torch: the regressor follows the tensor's dtype; float64 in, float64 out; differentiable
    tv = torch.tensor(v.reshape(3, 4, 778, 3), dtype=torch.float64, requires_grad=True)
    tj = joints_from_verts(tv, torch.from_numpy(reg))
    assert tj.shape == (3, 4, 21, 3) and tj.dtype == torch.float64
    np.testing.assert_allclose(tj.detach().numpy().reshape(n, 21, 3)[:, :16], ref, atol=2e-6)
    tj[..., 0, 0].sum().backward()  # d(wrist x)/d(vertex x) is the regressor's first row, in every window
    np.testing.assert_allclose(tv.grad[1, 2, :, 0].numpy(), reg[0], atol=1e-7)
    assert joints_from_verts(torch.from_numpy(v), reg).dtype == torch.float32  # a numpy regressor works too


def test_forward_matches_a_direct_smplx_call(tmp_path, model_dir, arrays):
    """Our layer (restricted loader, data_struct, blocks) == smplx loading a plain pickle itself."""
    import smplx
    import torch

    plain = dict(arrays)
    plain["shapedirs"] = np.asarray(arrays["shapedirs"])  # no chumpy: smplx can read it directly
    with open(tmp_path / "MANO_RIGHT.pkl", "wb") as fh:
        pickle.dump(plain, fh, protocol=2)
    n = 37
    rng = np.random.default_rng(2)
    go, hp, tr = rng.normal(scale=0.5, size=(n, 3)), rng.normal(scale=1.0, size=(n, 24)), rng.normal(size=(n, 3))
    betas = rng.normal(scale=0.5, size=(n, 10))
    ref = smplx.MANO(str(tmp_path / "MANO_RIGHT.pkl"), use_pca=True, num_pca_comps=24, flat_hand_mean=True,
                     batch_size=n)
    with torch.no_grad():
        out = ref(global_orient=torch.tensor(go, dtype=torch.float32), hand_pose=torch.tensor(hp, dtype=torch.float32),
                  transl=torch.tensor(tr, dtype=torch.float32), betas=torch.tensor(betas, dtype=torch.float32))
    layer = ManoLayer(load_mano(model_dir, "right"), block=8)  # several blocks
    v, j = layer(go, hp, tr, betas=betas)
    np.testing.assert_allclose(v, out.vertices.numpy(), atol=1e-5)
    np.testing.assert_allclose(j[:, :16], out.joints.numpy(), atol=1e-5)


def test_full_pose_layer(model_dir, arrays):
    layer = ManoLayer(load_mano(model_dir, "right"), use_pca=False)
    assert layer.pose_dim == 45
    pca = ManoLayer(load_mano(model_dir, "right"), use_pca=True, num_pca_comps=24)
    coeffs = np.random.default_rng(3).normal(size=(4, 24))
    full = coeffs @ arrays["hands_components"][:24]  # flat mean: the PCA pose in axis-angle
    v1, _ = layer(np.zeros((4, 3)), full, np.zeros((4, 3)))
    v2, _ = pca(np.zeros((4, 3)), coeffs, np.zeros((4, 3)))
    np.testing.assert_allclose(v1, v2, atol=1e-5)


def test_build_prints_nothing(model_dir, capfd):
    ManoLayer(load_mano(model_dir, "right"))
    assert "WARNING" not in capfd.readouterr().out


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch /tmp/hoi-pwned-by-test",))


def test_refuses_foreign_globals(tmp_path):
    if os.path.exists("/tmp/hoi-pwned-by-test"):
        os.remove("/tmp/hoi-pwned-by-test")
    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(pickle.dumps({"v_template": _Evil()}, protocol=2))
    with pytest.raises(InputError, match=r"(posix|os)\.system"):
        load_mano(p)
    assert not os.path.exists("/tmp/hoi-pwned-by-test")


@pytest.mark.parametrize("mutate, field", [
    (lambda a: a.pop("weights"), "weights"),
    (lambda a: a.__setitem__("posedirs", np.zeros((778, 3, 10))), "posedirs"),
    (lambda a: a.__setitem__("v_template", np.zeros((700, 3))), "v_template"),
    (lambda a: a.__setitem__("hands_mean", np.full(45, np.nan)), "hands_mean"),
])
def test_bad_model_files_name_the_field(tmp_path, arrays, mutate, field):
    bad = dict(arrays)
    mutate(bad)
    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(dumps_mano(bad))
    with pytest.raises(InputError) as err:
        load_mano(p)
    assert str(p) in str(err.value) and field in str(err.value)


def test_not_a_pickle(tmp_path):
    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(b"this is not a pickle")
    with pytest.raises(InputError, match="MANO_RIGHT.pkl"):
        load_mano(p)
