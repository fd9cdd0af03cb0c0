"""`hoi report`: the views live in a scratch store unless --keep-views; the store is only read."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import uuid

import numpy as np
import pytest
import torch
import zarr
from click.testing import CliRunner

import pipelines.report as R
from cli import cli
from hoidata import open_store
from hoidata import store as st
from hoidata.errors import HoiError, StoreError
from hoidata.perturb import mode_sigmas
from hstnet.train import TrainConfig, train
from pipelines.perturb import perturb_store
from pipelines.report import make_scratch_store, report

TASK = "perturbed/b-0.01-0.3"
PRED = "predictions/b-0.01-0.3-ckpt0"
FAST = dict(table=3, frames_sample=4, post_opt_iterations=2, seed=0)


def hashes(root) -> dict[str, str]:
    """sha256 of every file under ``root`` (relative path -> hex digest)."""
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def copy(src, dst):
    shutil.copytree(src, dst)
    return dst


@pytest.fixture
def sys_tmp(tmp_path, monkeypatch):
    """The system temp folder the report sees: a fresh one of this test (other processes on the
    machine use the real one, so 'nothing left behind' is checked here)."""
    d = tmp_path / "system-temp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


@pytest.fixture(scope="module")
def user(store, tmp_path_factory):
    """A user's store (train and val perturbed, as before training) and a tiny checkpoint
    trained on it. Read-only: tests copy it before anything writes."""
    d = tmp_path_factory.mktemp("report")
    out = copy(store, d / "user.zarr")
    perturb_store(out, mode="balanced", sigmas=mode_sigmas("balanced"), splits=["train", "val"], seed=0, workers=0)
    train(TrainConfig(store=str(out), out=str(d / "run"), preset="tiny", steps=2, batch_size=4, val_every=100,
                      val_windows=4, device="cpu"))
    return out, str(d / "run" / "best.pt")


@pytest.fixture(scope="module")
def kept(user, tmp_path_factory):
    """A copy of the user's store after ``report(keep_views=True)`` (table 3, one checkpoint)."""
    src, ck = user
    k = copy(src, tmp_path_factory.mktemp("kept") / "kept.zarr")
    res = report(k, checkpoints=[ck], keep_views=True, **FAST)
    return k, res


def _mpvpe_mm(store_path, view) -> float:
    g = zarr.open_group(str(store_path), mode="r", use_consolidated=False)
    pv = g[f"test/{view}/hand/verts"][:].astype(np.float64)
    cv = g["test/hand/verts"][:].astype(np.float64)
    return float(np.linalg.norm(pv - cv, axis=-1).mean() * 1000)


def _mpjpe16_mm(store_path, view) -> float:
    g = zarr.open_group(str(store_path), mode="r", use_consolidated=False)
    pj = g[f"test/{view}/hand/joints"][:, :16].astype(np.float64)
    cj = g["test/hand/joints"][:, :16].astype(np.float64)
    return float(np.linalg.norm(pj - cj, axis=-1).mean() * 1000)


def test_keep_views_writes_the_views_into_the_store(kept):
    k, res = kept
    g = zarr.open_group(str(k), mode="r", use_consolidated=False)
    for v in (TASK, PRED, f"{PRED}-coarse"):
        assert g[f"test/{v}"].attrs["complete"] is True
    assert g[f"test/{TASK}"].attrs["sigmas"] == {"trans": 0.01, "rot": 0.05, "pose": 0.3}
    views = res["tasks"][0]["result"]["views"]
    assert list(views) == [TASK, PRED]
    # the numbers are those of the views as stored (plain zarr reads, numpy)
    assert views[TASK]["mpvpe_mm"] == pytest.approx(_mpvpe_mm(k, TASK), rel=1e-9)
    assert views[PRED]["mpvpe_mm"] == pytest.approx(_mpvpe_mm(k, PRED), rel=1e-9)
    # MPJPE over the 16 MANO joints by default, the paper's joint set
    assert res["tasks"][0]["result"]["tips"]["convention"] == "none"
    assert views[TASK]["mpjpe_mm"] == pytest.approx(_mpjpe16_mm(k, TASK), rel=1e-6)
    assert views[TASK]["mpvpe_mm"] > views[PRED]["mpvpe_mm"] > 0
    assert res["views_kept"] is True
    assert res["text"].splitlines()[-1] == (f"The report's 3 views (1 perturbed, 2 predictions) are kept in the test "
                                            f"split of {k}; hoi inspect lists them.")


def test_default_report_leaves_the_store_as_it_was_with_the_same_numbers(user, kept, tmp_path, sys_tmp, caplog):
    src, ck = user
    a = copy(src, tmp_path / "a.zarr")
    before = hashes(a)
    caplog.set_level(logging.INFO, logger="hoi")
    res = report(a, checkpoints=[ck], **FAST)
    logs = caplog.messages
    assert hashes(a) == before
    assert os.listdir(sys_tmp) == []
    assert [t["result"]["views"] for t in res["tasks"]] == [t["result"]["views"] for t in kept[1]["tasks"]]
    assert [t["labels"] for t in res["tasks"]] == [t["labels"] for t in kept[1]["tasks"]]
    assert res["views_kept"] is False and res["tasks"][0]["result"]["store"] == str(a)
    frames = zarr.open_group(str(a), mode="r")["test/hand/verts"].shape[0]
    title = "GRAB-B (0.01 & 0.3)"
    noise = "translation sigma 0.01 m, global orientation sigma 0.05 rad, hand pose sigma 0.3 per coefficient, seed 0"
    assert logs[0].startswith("Copying the test split's clean arrays (")
    assert f"into a scratch store in {sys_tmp}{os.sep}hoi-report-" in logs[0] and f"not into {a}," in logs[0]
    assert logs[1:] == [f"{title}: perturbing the test split ({noise}).",
                        f"{title}: refining with {ck} (post-optimisation 2 iterations per clip).",
                        f"{title}: evaluating 2 views on {frames} frames (IV, C-IoU and PD on a seeded sample of 4 "
                        "frames)."]
    lines = res["text"].splitlines()
    assert lines[0] == f"Table 3, {title}: the test split with {noise}."
    assert lines[-1] == (f"The report's views were made in a scratch store and removed; {a} is unchanged "
                         "(--keep-views keeps them in the store).")


def test_a_rerun_reuses_the_stores_perturbed_view(kept, tmp_path, sys_tmp, caplog):
    k, res = kept
    want = res["tasks"][0]["result"]["views"][TASK]
    before = hashes(k)
    caplog.set_level(logging.INFO, logger="hoi")
    again = report(k, **FAST)  # default: copied into the scratch store
    logs = caplog.messages
    assert hashes(k) == before and os.listdir(sys_tmp) == []
    assert any("copying the store's perturbed/b-0.01-0.3" in m for m in logs)
    assert not any("perturbing" in m for m in logs)
    assert again["tasks"][0]["result"]["views"] == {TASK: want}
    k2 = copy(k, tmp_path / "k2.zarr")
    before = hashes(k2)
    caplog.clear()
    again = report(k2, keep_views=True, **FAST)  # in place: reused, nothing rewritten
    logs = caplog.messages
    assert any("reusing the store's perturbed/b-0.01-0.3" in m for m in logs)
    assert hashes(k2) == before and again["tasks"][0]["result"]["views"] == {TASK: want}


def test_a_failure_midway_removes_the_scratch_store(user, tmp_path, sys_tmp, monkeypatch, caplog):
    src, ck = user
    a = copy(src, tmp_path / "a.zarr")
    before = hashes(a)
    # refine fails after the perturbation with an error that names the scratch store
    def no_features(path, **kw):
        raise StoreError(f"{path}: view {kw['view']!r}: has no features/x_offset, which the checkpoint reads")

    real_refine = R.refine_store
    monkeypatch.setattr(R, "refine_store", no_features)
    caplog.set_level(logging.INFO, logger="hoi")
    with pytest.raises(StoreError, match="features/x_offset") as err:
        report(a, checkpoints=[ck], **FAST)
    monkeypatch.setattr(R, "refine_store", real_refine)
    logs = caplog.messages
    assert str(err.value).startswith(f"{a} (the report's scratch copy): view 'perturbed/b-0.01-0.3': has no ")
    assert str(sys_tmp) not in str(err.value)
    assert any("perturbing" in m for m in logs) and any("refining" in m for m in logs)
    assert os.listdir(sys_tmp) == [] and hashes(a) == before

    # Ctrl-C while the views are evaluated: the scratch store (then holding the view) goes too
    seen = []

    def interrupted(path, **kw):
        seen.append(os.path.isdir(os.path.join(path, "test", TASK, "hand", "verts")))
        seen.append(os.path.dirname(os.path.dirname(path)) == str(sys_tmp))
        raise KeyboardInterrupt

    monkeypatch.setattr(R, "evaluate_store", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report(a, **FAST)
    assert seen == [True, True]
    assert os.listdir(sys_tmp) == [] and hashes(a) == before


def test_row_labels_name_what_differs_from_the_paper(tmp_path):
    """Checkpoints that differ in window or gate, or whose weights are a moving average
    (``--ema``), get rows that say so (Table 1 at T = 120)."""
    import torch

    from hoidata.synth.hand_model import build_hand_arrays
    from hstnet.model import HSTNet, preset
    from pipelines.report import _label

    template = torch.as_tensor(build_hand_arrays()["v_template"], dtype=torch.float32)
    for overrides, trained, want in (({}, {}, "HST-Net [tiny]"),
                                     ({"window": 120, "gate": "frame"}, {"ema": None},
                                      "HST-Net [tiny, window=120, gate=frame]"),
                                     ({"gate": "temporal"}, {"ema": 0.995},
                                      "HST-Net [tiny, gate=temporal, ema=0.995]")):
        cfg = preset("tiny", **overrides)
        path = tmp_path / "ck.pt"
        torch.save({"model_name": "hstnet", "model_config": {**cfg.to_dict(), "preset": "tiny"},
                    "model": HSTNet(cfg, template).state_dict(), "template": template, "train_config": trained}, path)
        assert _label(path) == (want, "closest-vertex")


def test_table_3_refines_each_checkpoint_with_its_anchor(user, tmp_path, sys_tmp):
    """A checkpoint trained on the object-centre offsets (Tab. 3) is refined from those offsets:
    the report computes them on its perturbed view (which holds the closest-vertex ones) and
    labels the row with the anchor."""
    from pipelines.features import compute_features

    src, ck = user
    a = copy(src, tmp_path / "a.zarr")
    compute_features(a, view="perturbed/balanced", anchor="object-center", splits=["train", "val"])
    train(TrainConfig(store=str(a), out=str(tmp_path / "oc"), preset="tiny", steps=2, batch_size=4, val_every=100,
                      val_windows=4, device="cpu", anchor="object-center"))
    oc = str(tmp_path / "oc" / "best.pt")
    res = report(a, checkpoints=[ck, oc], keep_views=True, **FAST)
    labels = res["tasks"][0]["labels"]
    assert labels[PRED] == "HST-Net [tiny]"
    assert labels["predictions/b-0.01-0.3-ckpt1"] == "HST-Net [tiny, anchor=object-center]"
    root = zarr.open_group(str(a), mode="r")
    g = root["test"]
    # the offsets from each perturbed vertex to the object's posed surface centroid, in numpy
    centre = root["objects/points"][:].astype(np.float64).mean(axis=1)[g["frame/object"][:]]
    R_, t_ = g["object/rotation"][:].astype(np.float64), g["object/translation"][:].astype(np.float64)
    posed = np.einsum("fi,fij->fj", centre, R_) + t_
    want = posed[:, None] - g[f"{TASK}/hand/verts"][:].astype(np.float64)
    np.testing.assert_allclose(g[f"{TASK}/features/object_center_offset"][:], want, atol=2e-6)
    assert g["predictions/b-0.01-0.3-ckpt1"].attrs["checkpoint"] == oc


def test_the_scratch_store_holds_one_split_and_no_views(kept, tmp_path, sys_tmp):
    k, _ = kept
    tmp, work = make_scratch_store(str(k), "test")
    try:
        assert os.path.dirname(tmp) == str(sys_tmp) and os.path.basename(tmp).startswith("hoi-report-")
        s = open_store(work)
        assert s.splits == ["test"] and s["test"].views == ["clean"]
        assert st.hoi_attrs(st.open_group(work)) == st.hoi_attrs(zarr.open_group(str(k), mode="r"))
        meta = json.loads(open(os.path.join(work, "zarr.json")).read())["consolidated_metadata"]["metadata"]
        assert {n.split("/")[0] for n in meta} == {"objects", "test"}
        assert not any(n.startswith(("test/perturbed", "test/predictions")) for n in meta)
        # the clean arrays are the store's, file for file
        mine, theirs = hashes(work), hashes(k)
        copied = [f for f in theirs if f.startswith(("objects/", "test/"))
                  and not f.startswith(("test/perturbed/", "test/predictions/"))]
        assert copied and all(mine[f] == theirs[f] for f in copied)
        assert not any(f.startswith(("train/", "val/", "test/perturbed/", "test/predictions/")) for f in mine)
    finally:
        shutil.rmtree(tmp)


def test_no_room_in_the_temp_folder(kept, tmp_path, sys_tmp, monkeypatch, caplog):
    k, _ = kept
    real = shutil.disk_usage
    beside = os.path.dirname(os.path.abspath(k))

    def usage(path, room=None):
        u = real(path)
        free = 0 if os.path.abspath(path) == str(sys_tmp) else (room if room is not None else u.free)
        return u._replace(free=free)

    monkeypatch.setattr(R.shutil, "disk_usage", usage)
    caplog.set_level(logging.INFO, logger="hoi")
    tmp, work = make_scratch_store(str(k), "test")
    logs = caplog.messages
    try:
        assert os.path.dirname(tmp) == beside and open_store(work).splits == ["test"]
        assert logs[0].startswith(f"The system temp folder {sys_tmp} has 0 MB free")
    finally:
        shutil.rmtree(tmp)
    monkeypatch.setattr(R.shutil, "disk_usage", lambda p: usage(p, room=1000))
    listed = sorted(os.listdir(beside))
    with pytest.raises(HoiError, match="TMPDIR.*--keep-views"):
        make_scratch_store(str(k), "test")
    assert sorted(os.listdir(beside)) == listed and os.listdir(sys_tmp) == []


def test_a_remote_store_is_read_and_the_scratch_store_is_local(kept, sys_tmp, caplog):
    import fsspec

    k, res = kept
    fs = fsspec.filesystem("memory")
    root = f"/report-{uuid.uuid4().hex[:8]}/user.zarr"
    fs.put(str(k), root, recursive=True)
    try:
        before = {p: fs.cat_file(p) for p in fs.find(root)}
        caplog.set_level(logging.INFO, logger="hoi")
        again = report(f"memory://{root}", **FAST)
        logs = caplog.messages
        assert again["tasks"][0]["result"]["views"] == {TASK: res["tasks"][0]["result"]["views"][TASK]}
        assert f"a scratch store in {sys_tmp}{os.sep}hoi-report-" in logs[0]
        assert {p: fs.cat_file(p) for p in fs.find(root)} == before and os.listdir(sys_tmp) == []
    finally:
        fs.rm(root.rsplit("/", 1)[0], recursive=True)


def test_cli(user, kept, tmp_path, sys_tmp):
    src, ck = user
    r = CliRunner().invoke(cli, ["report", "--help"])
    assert "--keep-views" in r.output and "clean hand" in r.output and "--quiet" in r.output
    a = copy(src, tmp_path / "a.zarr")
    before = hashes(a)
    args = ["report", str(a), "--table", "3", "--frames-sample", "4", "--json"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)[0]["rows"]
    assert rows == {"Perturbation": kept[1]["tasks"][0]["result"]["views"][TASK]}
    assert "GRAB-B (0.01 & 0.3): perturbing the test split" in r.stderr
    assert hashes(a) == before and os.listdir(sys_tmp) == []

    r = CliRunner().invoke(cli, args + ["--keep-views", "--quiet"])
    assert r.exit_code == 0, r.output
    assert r.stderr == "" and json.loads(r.stdout)[0]["rows"] == rows
    assert zarr.open_group(str(a), mode="r")[f"test/{TASK}"].attrs["complete"] is True

    # a checkpoint that is no model: one line, before any view is made
    bad = tmp_path / "bad.pt"
    torch.save({"something": torch.zeros(3)}, bad)
    b = copy(src, tmp_path / "b.zarr")
    before = hashes(b)
    r = CliRunner().invoke(cli, ["report", str(b), "--table", "3", "--checkpoint", str(bad)])
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert r.stderr.strip().splitlines() == [f"error: {bad}: field 'model_name': missing (not a hoi training "
                                             "checkpoint)"]
    assert hashes(b) == before and os.listdir(sys_tmp) == []


def test_a_killed_reports_scratch_folder_is_removed_by_the_next(store, tmp_path, sys_tmp):
    """SIGKILL leaves no chance to clean up: the next report removes the scratch folders of
    this host's dead report processes, and nothing else (a live process's folder, another
    host's, a symlink, a file)."""
    import signal
    import subprocess
    import sys

    code = ("import sys, tempfile, time; tempfile.tempdir = sys.argv[1]; "
            "from pipelines.report import make_scratch_store; "
            "make_scratch_store(sys.argv[2], 'test'); print('ready', flush=True); time.sleep(600)")
    child = subprocess.Popen([sys.executable, "-c", code, str(sys_tmp), str(store)], stdout=subprocess.PIPE,
                             text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert child.stdout.readline().strip() == "ready"
    (left,) = os.listdir(sys_tmp)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    host = R._host()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        keep = [f"hoi-report-{host}-{sleeper.pid}-abc123", f"hoi-report-otherhost-{child.pid}-abc123"]
        for k in keep:
            (sys_tmp / k).mkdir()
        target = tmp_path / "target"
        target.mkdir()
        (target / "precious").write_text("x")
        (sys_tmp / f"hoi-report-{host}-{child.pid}-link1").symlink_to(target)
        (sys_tmp / f"hoi-report-{host}-{child.pid}-file1").write_text("not a folder")
        assert left.startswith(f"hoi-report-{host}-{child.pid}-") and os.listdir(sys_tmp / left)
        tmp, _ = make_scratch_store(str(store), "test")
        shutil.rmtree(tmp)
        assert sorted(os.listdir(sys_tmp)) == sorted(keep + [f"hoi-report-{host}-{child.pid}-link1",
                                                            f"hoi-report-{host}-{child.pid}-file1"])
        assert (target / "precious").read_text() == "x"
    finally:
        sleeper.kill()
        sleeper.wait()
