"""Inputs that used to give exit 0 and wrong results.

* an input view with a chunk deleted (zarr reads it as NaN) or cut short: ``hoi baseline``,
  ``hoi refine`` and ``hoi eval`` refuse with one line naming the array, the chunk and its
  frames, and no output view is marked complete;
* Savitzky-Golay parameters that would return the input unchanged;
* ``--split-file`` files with a split named like a store group, ``{}``, an object in two splits,
  a split naming only objects the root does not have;
* non-finite or out-of-range float options (CLI and Python API), and NaN in attrs;
* source coordinates beyond float32 or absurd for a hand, under the default dask settings
  (the per-case checks are in the bad-input corpus, tests/data/make_bad_corpus.py).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli import cli
from hoidata.errors import InputError
from relharness import hash_tree, record_guard, store_digest

pytestmark = pytest.mark.slow

VIEW = "perturbed/balanced"
ARRAY = f"test/{VIEW}/hand/verts"


def _guard(case: str, what: str, command: str, message: str, kept: str) -> None:
    record_guard(case, group="silent wrong results", what=what, command=command, message=message, kept=kept)


def _refused(r, *, code=None) -> str:
    """The one error line of a refused command (nothing else on stderr, on a dask cluster too),
    checked for the invariants."""
    assert r.exit_code not in (0, None), f"accepted:\n{r.output}"
    if code is not None:
        assert r.exit_code == code, r.output
    assert "Traceback" not in r.output, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def _chunk_files(store: Path, array: str) -> list[Path]:
    return sorted(p for p in (store / array / "c").rglob("*") if p.is_file())


def _delete_chunk(store: Path) -> str:
    p = _chunk_files(store, ARRAY)[1]
    p.unlink()
    return "/".join(p.relative_to(store / ARRAY).parts)


def _truncate_chunk(store: Path) -> str:
    p = _chunk_files(store, ARRAY)[1]
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return "/".join(p.relative_to(store / ARRAY).parts)


@pytest.fixture(scope="module")
def run_ckpt(ref_perturb, tmp_path_factory):
    """A 1-step tiny checkpoint trained on the reference perturbed store (read only here)."""
    run = tmp_path_factory.mktemp("sw-run") / "run"
    r = CliRunner().invoke(cli, ["train", str(ref_perturb.pstore), "--out", str(run), "--view", VIEW, "--preset",
                                 "tiny", "--steps", "1", "--batch-size", "2", "--val-every", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    return run / "best.pt"


def _commands(store: Path, ckpt: Path) -> dict[str, list[str]]:
    return {
        "baseline": ["baseline", str(store), "--view", VIEW, "--method", "gaussian", "--name", "g", "--quiet"],
        "refine": ["refine", str(store), "--checkpoint", str(ckpt), "--view", VIEW, "--split", "test", "--name",
                   "r", "--no-post-opt", "--quiet"],
        "eval": ["eval", str(store), "--split", "test", "--view", VIEW, "--frames-sample", "4", "--quiet"],
    }


DAMAGES = {"deleted": _delete_chunk, "truncated": _truncate_chunk}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("command", ["baseline", "refine", "eval"])
def test_damaged_input_view_is_refused(ref_perturb, run_ckpt, tmp_path, command, damage):
    store = tmp_path / "s.zarr"
    shutil.copytree(ref_perturb.pstore, store)
    chunk = DAMAGES[damage](store)
    before = store_digest(store)
    argv = _commands(store, run_ckpt)[command]
    line = _refused(CliRunner().invoke(cli, argv))
    assert line.startswith("error: "), line
    c0 = int(json.loads((store / ARRAY / "zarr.json").read_text())["chunk_grid"]["configuration"]["chunk_shape"][0])
    i = int(chunk.split("/")[1])
    assert f"{store}: {ARRAY}: chunk {chunk} (frames {i * c0}-{(i + 1) * c0 - 1})" in line, line
    assert ("missing" if damage == "deleted" else "unreadable") in line, line
    after = store_digest(store)
    # the input is untouched; whatever a refused run began is not marked complete
    changed = [k for k in before if after.get(k) != before[k]]
    assert not changed, changed[:5]
    new_views = {k.split("/")[2] for k in after
                 if k not in before and k.startswith("test/predictions/") and k.count("/") > 2}
    for v in new_views:
        attrs = json.loads((store / "test/predictions" / v / "zarr.json").read_text())["attributes"]
        assert attrs.get("complete") is False, (v, attrs)
    # the chunk list and every chunk's blosc header are checked before any output view is begun
    assert not new_views, new_views
    msg = line[len("error: "):].replace(str(store), "<tmp>/s.zarr")
    _guard(f"{command}-{damage}-chunk", f"input view chunk {damage} ({ARRAY})", f"hoi {' '.join(argv[:1])} ...",
           msg, "store bytes; no output view marked complete")


# --------------------------------------------------------------------------- smoothing parameters


SAVGOL = [
    ("even-window", ["--window", "4", "--polyorder", "9"], "--window"),
    ("polyorder-fits-window", ["--window", "9", "--polyorder", "8"], "--polyorder"),
    ("polyorder-above-window", ["--window", "5", "--polyorder", "9"], "--polyorder"),
]


@pytest.mark.parametrize("case, opts, option", SAVGOL, ids=[c[0] for c in SAVGOL])
def test_savgol_parameters_that_do_not_smooth(ref_perturb, case, opts, option):
    store = ref_perturb.pstore
    before = store_digest(store)
    argv = ["baseline", str(store), "--view", VIEW, "--method", "savgol", "--name", "sg", "--quiet"] + opts
    line = _refused(CliRunner().invoke(cli, argv), code=2)
    assert line.startswith(f"error: {option}: "), line
    assert store_digest(store) == before
    _guard(f"savgol-{case}", f"savgol {' '.join(opts)}", "hoi baseline --method savgol " + " ".join(opts),
           line[len("error: "):], "store bytes")


def test_savgol_clip_shorter_than_window():
    from hoidata.smoothing import effective_window, smooth_clip

    x = np.random.default_rng(0).normal(size=(7, 4, 3))
    assert effective_window(9, 7) == 7
    assert not np.allclose(smooth_clip(x, "savgol", window=9, polyorder=2), x)  # clamped to 7, still smooths
    with pytest.raises(ValueError, match="fits exactly"):
        smooth_clip(x, "savgol", window=9, polyorder=6)  # a 7-frame window and order 6: the input itself


# --------------------------------------------------------------------------- --split-file


SPLITS = [
    ("store-group", {"objects": ["mug"], "train": ["apple"]}, "objects", "group"),
    ("empty", {}, None, "no splits"),
    ("object-in-two", {"train": ["mug", "apple"], "test": ["mug"]}, "test", "'mug' is also in split 'train'"),
    ("only-unknown", {"train": ["mug"], "test": ["spaceship", "teapot"]}, "test", "names no object"),
    ("empty-list", {"train": ["mug"], "val": []}, "val", "lists no objects"),
    ("case-twin", {"test": ["mug"], "Test": ["apple"]}, "Test", "only in case"),
]


@pytest.mark.parametrize("case, splits, field, words", SPLITS, ids=[c[0] for c in SPLITS])
def test_bad_splits_file(ref_grab, tmp_path, case, splits, field, words):
    f = tmp_path / "splits.json"
    f.write_text(json.dumps(splits))
    out = tmp_path / "out.zarr"
    argv = ["prepare", "grab", str(ref_grab.grab_root), "--mano", str(ref_grab.grab_root / "mano"), "--out",
            str(out), "--split-file", str(f), "--quiet"]  # default workers: refused before the cluster starts
    line = _refused(CliRunner().invoke(cli, argv))
    where = "--split-file" if case == "only-unknown" else str(f)
    head = f"error: {where}: {field}: " if field else f"error: {where}: "
    assert line.startswith(head), line
    assert words in line, line
    assert not out.exists()
    _guard(f"splits-{case}", f"--split-file {json.dumps(splits)}", "hoi prepare grab ... --split-file FILE",
           line[len("error: "):].replace(str(f), "<tmp>/splits.json"), "no store written")


def test_split_file_with_a_split_named_twice(tmp_path):
    from pipelines.prepare import load_splits

    f = tmp_path / "s.json"
    f.write_text('{"test": ["mug"], "test": ["apple"]}')
    with pytest.raises(InputError, match="split named twice"):
        load_splits(f)


def test_split_naming_some_unknown_objects_warns_once(caplog):
    from pipelines.prepare import check_split_coverage

    check_split_coverage({"test": ["mug", "teapot"], "train": ["apple"]}, {"mug", "apple", "camera"}, "object")
    assert [r.levelname for r in caplog.records] == ["WARNING"]
    assert caplog.messages == ["warning: --split-file: split 'test': 1 object(s) not in this source, ignored: teapot"]


# --------------------------------------------------------------------------- numeric options


OPTIONS = [
    ("prepare-grab-max-distance-nan", ["prepare", "grab", "{r}", "--mano", "{r}", "--out", "{o}"], "--max-distance",
     "nan"),
    ("prepare-ho3d-max-distance-neg", ["prepare", "ho3d", "{r}", "--mano", "{r}", "--models", "{r}", "--out", "{o}"],
     "--max-distance", "-1"),
    ("prepare-ho3d-fps-inf", ["prepare", "ho3d", "{r}", "--mano", "{r}", "--models", "{r}", "--out", "{o}"], "--fps",
     "inf"),
    ("perturb-sigma-trans-nan", ["perturb", "{o}", "--mode", "balanced"], "--sigma-trans", "nan"),
    ("perturb-sigma-trans-negative", ["perturb", "{o}", "--mode", "balanced"], "--sigma-trans", "-0.01"),
    ("perturb-sigma-rot-inf", ["perturb", "{o}", "--mode", "balanced"], "--sigma-rot", "inf"),
    ("perturb-sigma-pose-huge", ["perturb", "{o}", "--mode", "pose"], "--sigma-pose", "1e30"),
    ("baseline-sigma-nan", ["baseline", "{o}", "--view", VIEW, "--method", "gaussian"], "--sigma", "nan"),
    ("train-lr-nan", ["train", "{o}", "--out", "{r}"], "--lr", "nan"),
    ("train-weight-decay-neg", ["train", "{o}", "--out", "{r}"], "--weight-decay", "-1e-3"),
    ("train-ema-one", ["train", "{o}", "--out", "{r}"], "--ema", "1"),
    ("refine-w-accel-inf", ["refine", "{o}", "--checkpoint", "{r}"], "--w-accel", "inf"),
    ("refine-w-pose-vel-nan", ["refine", "{o}", "--checkpoint", "{r}"], "--w-pose-vel", "NaN"),
]


@pytest.mark.parametrize("case, argv, option, value", OPTIONS, ids=[c[0] for c in OPTIONS])
def test_non_finite_or_out_of_range_option(tmp_path, case, argv, option, value):
    r_dir, o = tmp_path / "in", tmp_path / "out.zarr"
    args = [a.replace("{r}", str(r_dir)).replace("{o}", str(o)) for a in argv] + [option, value]
    before = hash_tree(tmp_path)
    line = _refused(CliRunner().invoke(cli, args), code=2)
    assert f": Invalid value for '{option}': " in line, line
    assert hash_tree(tmp_path) == before and not o.exists()
    _guard(f"option-{case}", f"{option} {value}", f"hoi {' '.join(argv[:2]) if argv[0] == 'prepare' else argv[0]} "
           f"{option} {value}", line, "nothing written")


def test_python_api_refuses_non_finite_numbers(tmp_path):
    from hoidata.perturb import Sigmas, mode_sigmas
    from hoidata.smoothing import check_params
    from hoidata.store import json_safe
    from hstnet.postopt import PostOptConfig
    from hstnet.train import TrainConfig
    from pipelines.baseline import run_baseline
    from pipelines.prepare import PrepareParams, check_splits

    nan, inf = math.nan, math.inf
    with pytest.raises(InputError, match="--max-distance"):
        PrepareParams(max_distance=nan)
    with pytest.raises(InputError, match="objects"):
        PrepareParams(splits={"objects": ["mug"]})
    with pytest.raises(InputError, match="--sigma-trans"):
        mode_sigmas("balanced", trans=nan)
    with pytest.raises(InputError, match="--sigma-rot"):
        Sigmas(rot=-0.1)
    with pytest.raises(InputError, match="--lr"):
        TrainConfig(store="x", lr=nan)
    with pytest.raises(InputError, match="--ema"):
        TrainConfig(store="x", ema=nan)
    with pytest.raises(InputError, match="--w-accel"):
        PostOptConfig(w_accel=inf)
    with pytest.raises(InputError, match="post_opt.lr_transl"):
        PostOptConfig(lr_transl=0.0)
    with pytest.raises(InputError, match="--sigma"):
        check_params("gaussian", sigma=nan)
    missing = tmp_path / "none.zarr"
    with pytest.raises(InputError, match="--polyorder"):  # before the store is even opened
        run_baseline(missing, view=VIEW, method="savgol", window=5, polyorder=4)
    with pytest.raises(ValueError, match=r"attrs a\.b\[1\]: nan"):
        json_safe({"a": {"b": [1.0, np.float32("nan")]}})
    with pytest.raises(InputError, match="also in split"):
        check_splits({"a": ["x"], "b": ["x"]})
    # finite values in range pass, as given
    assert PrepareParams(max_distance=0.3).max_distance == 0.3
    assert mode_sigmas("translation", trans=0.02).trans == 0.02
    assert json_safe({"x": np.float64(1.5), "y": [np.int32(2)]}) == {"x": 1.5, "y": [2]}


# --------------------------------------------------------------------------- source ranges


@pytest.fixture(scope="module")
def small_root(tmp_path_factory):
    from pipelines.synth import synth_grab

    root = tmp_path_factory.mktemp("sw-grab") / "root"
    synth_grab(root, subjects=1, sequences_per_subject=2, frames=240, seed=0)
    return root


def test_absurd_source_coordinates_default_workers(small_root, tmp_path):
    """The corpus cases run in-process (--workers 0); this one runs on the default local dask
    cluster: the refusal still names the file and the field, as one line."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
    import make_bad_corpus as corpus

    root = tmp_path / "root"
    shutil.copytree(small_root, root)
    first = root / "grab/s1/camera_takepicture_1.npz"
    data = corpus._npz_dict(first)
    data["rhand"]["params"]["transl"] = np.asarray(data["rhand"]["params"]["transl"], np.float64) + 1e5
    corpus._write_npz(first, data)
    before = hash_tree(root)
    out = tmp_path / "out.zarr"
    argv = ["prepare", "grab", str(root), "--mano", str(root / "mano"), "--out", str(out), "--quiet", "--points",
            "200", "--window", "10", "--stride", "5"]
    line = _refused(CliRunner().invoke(cli, argv))
    assert line.startswith(f"error: {first}: rhand.params.transl: 1e+05 at frame 0 is beyond 100 m"), line
    assert hash_tree(root) == before
    if out.exists():  # a prepare that started: left incomplete, refused by readers
        r2 = CliRunner().invoke(cli, ["inspect", str(out)])
        assert r2.exit_code != 0 and "hoi.complete" in r2.stderr, r2.output
    _guard("grab-absurd-transl-dask", "rhand.params.transl + 1e5 m, local dask cluster",
           "hoi prepare grab ROOT ... (default --workers)", line[len("error: "):].replace(str(root), "<tmp>/root"),
           "source files; no complete store")


def test_perturb_refuses_a_missing_chunk_of_its_input(ref_grab, tmp_path):
    """perturb reads the clean hand's MANO parameters: a chunk of them missing would read as NaN
    and give a NaN view; refused (default --workers) before any view is begun."""
    store = tmp_path / "s.zarr"
    shutil.copytree(ref_grab.store, store)
    arr = "test/hand/params/transl"
    gone = _chunk_files(store, arr)[1]
    gone.unlink()
    key = "/".join(gone.relative_to(store / arr).parts)
    before = store_digest(store)
    r = CliRunner().invoke(cli, ["perturb", str(store), "--mode", "pose", "--quiet"])
    line = _refused(r)
    assert f"{store}: {arr}: chunk {key} " in line and "missing" in line, line
    assert store_digest(store) == before and not (store / "test" / "perturbed").exists()
    _guard("perturb-deleted-chunk", f"clean input chunk deleted ({arr})", "hoi perturb STORE --mode pose",
           line[len("error: "):].replace(str(store), "<tmp>/s.zarr"), "store bytes; no view begun")
