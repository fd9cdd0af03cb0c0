"""Never lose a user's data: a command replaces only what it can prove is its own
output (a hoi store, a hoi run, a render of its format), and only with ``--overwrite``.

Every refused case must exit non-zero with exactly one stderr line, ``error: ...``, naming the
path and the option, no traceback, and leave the user's bytes as they were (sha256 of every
file, ``os.readlink`` of links, the target store's files); nothing new appears beside them.
Prepare refusals run with the default worker count (a local dask cluster).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli import cli
from relharness import hash_tree, record_guard

pytestmark = pytest.mark.slow

TRAIN = ["--view", "perturbed/balanced", "--preset", "tiny", "--steps", "2", "--batch-size", "2", "--val-every", "2",
         "--log-every", "1", "--quiet"]


def _state(path: Path) -> dict:
    """Everything a refused command must not change at ``path``: a link's target text, a file's or
    a folder's bytes (file by file); ``None`` for nothing there."""
    if os.path.islink(path):
        return {"link": os.readlink(path)}
    if path.is_file():
        return {"file": hashlib.sha256(path.read_bytes()).hexdigest()}
    if path.is_dir():
        return {"dir": hash_tree(path), "entries": sorted(os.listdir(path))}
    return {"absent": True}


def _listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


def _refused(argv: list, tmp: Path, *names: str) -> str:
    """Run ``hoi ARGV``; assert a one-line refusal naming each of ``names``; return that line with
    ``tmp`` written ``<tmp>``."""
    r = CliRunner().invoke(cli, [str(a) for a in argv])
    assert r.exit_code not in (0, None), f"accepted: hoi {' '.join(map(str, argv))}\n{r.output}"
    assert "Traceback" not in r.output and "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one stderr line, got:\n{r.stderr}"
    line = lines[0]
    assert line.startswith("error: "), line
    for n in names:
        assert n in line, f"{n!r} not named in: {line}"
    return line.replace(str(tmp), "<tmp>")


def _guard(case: str, what: str, command: str, message: str, kept: str) -> None:
    record_guard(case, group="data loss", what=what, command=command, message=message, kept=kept)


@pytest.fixture(scope="module")
def grab_in(ref_grab):
    """The GRAB root and MANO folder of the suite's reference store (inputs of every prepare here)."""
    return ["prepare", "grab", ref_grab.grab_root, "--mano", ref_grab.grab_root / "mano", "--quiet"]


# --------------------------------------------------------------------------- prepare --out


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
def test_prepare_out_link_to_store(ref_perturb, grab_in, tmp_path, overwrite):
    target = tmp_path / "real.zarr"
    shutil.copytree(ref_perturb.pstore, target)  # with perturbed/balanced views: the old bug deleted these
    link = tmp_path / "link.zarr"
    link.symlink_to(target)
    before, parent = (_state(link), _state(target)), _listing(tmp_path)
    flags = ["--overwrite"] if overwrite else []
    msg = _refused(grab_in + ["--out", link] + flags, tmp_path, str(link), "--out", "symbolic link")
    assert (_state(link), _state(target)) == before and _listing(tmp_path) == parent
    r = CliRunner().invoke(cli, ["inspect", str(target)])  # the target is still complete for every reader
    assert r.exit_code == 0, r.output
    if overwrite:
        _guard("prepare-out-link-to-store", "--out is a symbolic link to a hoi store, with --overwrite",
               "hoi prepare grab ROOT --mano M --out link.zarr --overwrite", msg,
               "the link, every file of its target store (complete, views kept)")


@pytest.mark.parametrize("kind", ["to-file", "dangling"])
def test_prepare_out_link_other(grab_in, tmp_path, kind):
    link = tmp_path / "out.zarr"
    target = tmp_path / ("notes.txt" if kind == "to-file" else "gone.zarr")
    if kind == "to-file":
        target.write_text("my notes\n")
    link.symlink_to(target)
    before, parent = (_state(link), _state(target)), _listing(tmp_path)
    msg = _refused(grab_in + ["--out", link, "--overwrite"], tmp_path, str(link), "--out")
    assert (_state(link), _state(target)) == before and _listing(tmp_path) == parent
    _guard(f"prepare-out-link-{kind}", f"--out is a symbolic link {'to a file' if kind == 'to-file' else '(dangling)'}"
           ", with --overwrite", "hoi prepare grab ROOT --mano M --out out.zarr --overwrite", msg,
           "the link" + (" and its target's bytes" if kind == "to-file" else ", nothing created at its target"))


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
def test_prepare_out_regular_file(grab_in, tmp_path, overwrite):
    out = tmp_path / "results.zarr"
    out.write_bytes(b"not a store, a user's file\n" * 10)
    before, parent = _state(out), _listing(tmp_path)
    msg = _refused(grab_in + ["--out", out] + (["--overwrite"] if overwrite else []), tmp_path, str(out), "--out")
    assert _state(out) == before and _listing(tmp_path) == parent  # no NAME.hoi-tmp-*-old, no ledger
    _guard(f"prepare-out-file{'-overwrite' if overwrite else ''}",
           f"--out is an existing regular file{', with --overwrite' if overwrite else ''}",
           f"hoi prepare grab ROOT --mano M --out results.zarr{' --overwrite' if overwrite else ''}", msg,
           "the file's bytes, nothing created beside it")


def test_prepare_out_foreign_folder(grab_in, tmp_path):
    out = tmp_path / "data"
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "a.npy").write_bytes(b"\x93NUMPY" + b"0" * 64)
    (out / "README").write_text("mine\n")
    (out / "old.zarr").mkdir()  # a hoi store inside --out does not make --out one
    (out / "old.zarr" / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group",
                                                            "attributes": {"hoi": {"schema": 1}}}))
    before, parent = _state(out), _listing(tmp_path)
    msg = _refused(grab_in + ["--out", out, "--overwrite"], tmp_path, str(out), "--out", "not a hoi store")
    assert _state(out) == before and _listing(tmp_path) == parent
    _guard("prepare-out-foreign-folder", "--out is a folder that is not a store (files, a store inside it), with "
           "--overwrite",
           "hoi prepare grab ROOT --mano M --out data --overwrite", msg, "every file of the folder")


def test_prepare_out_foreign_zarr(grab_in, tmp_path):
    import zarr

    out = tmp_path / "other.zarr"
    g = zarr.open_group(str(out), mode="w", attributes={"project": "someone else's"})
    g.create_array("x", shape=(4,), dtype="int32")[:] = [1, 2, 3, 4]
    before, parent = _state(out), _listing(tmp_path)
    msg = _refused(grab_in + ["--out", out, "--overwrite"], tmp_path, str(out), "--out", "'hoi'")
    assert _state(out) == before and _listing(tmp_path) == parent
    _guard("prepare-out-foreign-zarr", "--out is a Zarr store that hoi did not write, with --overwrite",
           "hoi prepare grab ROOT --mano M --out other.zarr --overwrite", msg, "every file of that store")


def test_prepare_out_inside_store(ref_grab, grab_in, tmp_path):
    base = tmp_path / "base.zarr"
    shutil.copytree(ref_grab.store, base)
    before = _state(base)
    inner = base / "extra.zarr"
    msg = _refused(grab_in + ["--out", inner], tmp_path, str(inner), "--out", f"inside the store {base}")
    assert _state(base) == before and not inner.exists()
    assert CliRunner().invoke(cli, ["inspect", str(base)]).exit_code == 0
    # a folder below the store, not only directly in it
    deeper = base / "train" / "x" / "y.zarr"
    _refused(grab_in + ["--out", deeper, "--overwrite"], tmp_path, "--out", f"inside the store {base}")
    assert _state(base) == before
    _guard("prepare-out-inside-store", "--out inside an existing store (base.zarr/extra.zarr)",
           "hoi prepare grab ROOT --mano M --out base.zarr/extra.zarr", msg, "every file of the outer store")


def test_prepare_resume_keeps_views_of_an_unfinished_store(ref_perturb, grab_in, tmp_path):
    """What the old symlink bug left (a store with views marked incomplete, no ledger): --resume
    used to rebuild it and delete its perturbed views; now it refuses and names them."""
    import zarr

    out = tmp_path / "s.zarr"
    shutil.copytree(ref_perturb.pstore, out)
    g = zarr.open_group(str(out), mode="r+")
    g.attrs["hoi"] = {**g.attrs["hoi"], "complete": False, "writing": True}
    before = _state(out)
    argv = ["prepare", "grab", ref_perturb.grab_root, "--mano", ref_perturb.grab_root / "mano",
            "--chunk", "32", "--points", "2000", "--quiet", "--out", out, "--resume"]
    msg = _refused(argv, tmp_path, str(out), "perturbed/balanced", "--overwrite")
    assert _state(out) == before
    _guard("prepare-resume-views", "--resume on an incomplete store that holds views and no ledger",
           "hoi prepare grab ROOT --mano M --out s.zarr --resume", msg, "every file of the store, its views")


def test_store_debris_removed_only_when_ours(tmp_path):
    from hoidata.outputs import remove_store_debris

    base = tmp_path / "grab.zarr"
    ours = tmp_path / "grab.zarr.hoi-tmp-0123abcd"
    (ours / "objects").mkdir(parents=True)
    (ours / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group",
                                                "attributes": {"hoi": {"schema": 1, "complete": False}}}))
    partial = tmp_path / "grab.zarr.hoi-tmp-89abcdef"  # killed while zarr wrote its first zarr.json
    partial.mkdir()
    (partial / ("zarr.json." + "0" * 32 + ".partial")).write_text("{")
    user_file = tmp_path / "grab.zarr.hoi-tmp-deadbeef-old"  # what the old bug made of a user's file
    user_file.write_text("the user's file\n")
    user_dir = tmp_path / "grab.zarr.hoi-tmp-feedf00d"
    user_dir.mkdir()
    (user_dir / "keep.txt").write_text("keep\n")
    link = tmp_path / "grab.zarr.hoi-tmp-00000000"
    link.symlink_to(ours)
    other = tmp_path / "grab.zarr.hoi-tmp-nothex00"
    shutil.copytree(ours, other)
    kept = {p: _state(p) for p in (user_file, user_dir, link, other)}
    remove_store_debris(str(base))
    assert not ours.exists() and not partial.exists()
    assert {p: _state(p) for p in kept} == kept


# --------------------------------------------------------------------------- train --out


@pytest.fixture(scope="module")
def run_dir(ref_perturb, tmp_path_factory):
    run = tmp_path_factory.mktemp("dl-run") / "run"
    r = CliRunner().invoke(cli, ["train", str(ref_perturb.pstore), "--out", str(run)] + TRAIN)
    assert r.exit_code == 0, r.output
    return run


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
def test_train_out_foreign_config_and_log(ref_perturb, tmp_path, overwrite):
    out = tmp_path / "exp"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"lr": 0.1, "notes": "my experiment"}))
    (out / "log.jsonl").write_text('{"step": 1, "loss": 3.0}\n')
    before = _state(out)
    msg = _refused(["train", ref_perturb.pstore, "--out", out] + TRAIN + (["--overwrite"] if overwrite else []),
                   tmp_path, str(out), "--out", "config.json")
    assert _state(out) == before
    _guard(f"train-out-foreign-run{'-overwrite' if overwrite else ''}",
           "--out holds a config.json and log.jsonl hoi did not write" + (", with --overwrite" if overwrite else ""),
           f"hoi train STORE --out exp{' --overwrite' if overwrite else ''}", msg, "config.json, log.jsonl")


def test_train_out_foreign_files(ref_perturb, tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "table.csv").write_text("a,b\n1,2\n")
    before = _state(out)
    msg = _refused(["train", ref_perturb.pstore, "--out", out, "--overwrite"] + TRAIN, tmp_path, str(out), "--out",
                   "table.csv")
    assert _state(out) == before
    _guard("train-out-foreign-files", "--out is a folder of other files (no run record), with --overwrite",
           "hoi train STORE --out results --overwrite", msg, "every file of the folder")


@pytest.mark.parametrize("kind", ["to-run", "to-file", "dangling"])
def test_train_out_link(ref_perturb, run_dir, tmp_path, kind):
    link = tmp_path / "run"
    target = {"to-run": run_dir, "to-file": tmp_path / "f.txt", "dangling": tmp_path / "nowhere"}[kind]
    if kind == "to-file":
        target.write_text("x\n")
    link.symlink_to(target)
    before, parent = (_state(link), _state(target)), _listing(tmp_path)
    for flags in ([], ["--overwrite"], ["--resume"]):
        msg = _refused(["train", ref_perturb.pstore, "--out", link] + TRAIN + flags, tmp_path, str(link), "--out",
                       "symbolic link")
        assert (_state(link), _state(target)) == before and _listing(tmp_path) == parent
    if kind == "to-run":
        msg = msg.replace(str(run_dir), "<run>")
    _guard(f"train-out-link-{kind}", f"--out is a symbolic link {kind.replace('-', ' ')} (plain, --overwrite, "
           "--resume)", "hoi train STORE --out run --resume", msg,
           "the link" + {"to-run": " and every file of the run it points to", "to-file": " and the file",
                         "dangling": ", nothing created at its target"}[kind])


def test_train_out_file_store_and_inside_store(ref_perturb, tmp_path):
    f = tmp_path / "run"
    f.write_text("a file\n")
    before = _state(f)
    msg = _refused(["train", ref_perturb.pstore, "--out", f, "--overwrite"] + TRAIN, tmp_path, str(f), "--out")
    assert _state(f) == before
    _guard("train-out-file", "--out is a regular file, with --overwrite", "hoi train STORE --out run --overwrite",
           msg, "the file's bytes")
    store = tmp_path / "s.zarr"
    shutil.copytree(ref_perturb.pstore, store)
    sb = _state(store)
    inner = store / "runs" / "a"
    msg = _refused(["train", store, "--out", inner] + TRAIN, tmp_path, str(inner), "--out", "inside the store")
    assert _state(store) == sb and not (store / "runs").exists()
    _guard("train-out-inside-store", "--out inside the store it trains on (s.zarr/runs/a)",
           "hoi train s.zarr --out s.zarr/runs/a", msg, "every file of the store")
    msg = _refused(["train", store, "--out", store, "--overwrite"] + TRAIN, tmp_path, str(store), "--out", "Zarr")
    assert _state(store) == sb
    _guard("train-out-store", "--out is a store, with --overwrite", "hoi train s.zarr --out s.zarr --overwrite",
           msg, "every file of the store")


def test_train_existing_run_refused_then_replaced(ref_perturb, run_dir, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    (run / "curves.png").write_bytes(b"\x89PNG\r\n\x1a\n a plot the user saved here")
    with open(run / "log.jsonl", "a") as fh:  # a line only the old run has
        fh.write(json.dumps({"step": 999, "loss": 1.0}) + "\n")
    before = _state(run)
    msg = _refused(["train", ref_perturb.pstore, "--out", run] + TRAIN, tmp_path, str(run), "--out", "--overwrite")
    assert _state(run) == before
    _guard("train-out-existing-run", "--out is a previous hoi run, without --resume or --overwrite",
           "hoi train STORE --out run", msg, "config.json, log.jsonl, last.pt, best.pt")
    # --overwrite with a store that is refused: the old run stays whole (files go only once set up)
    missing = tmp_path / "missing.zarr"
    r = CliRunner().invoke(cli, ["train", str(missing), "--out", str(run), "--overwrite"] + TRAIN)
    assert r.exit_code != 0 and str(missing) in r.stderr and _state(run) == before
    # --overwrite with a good store replaces the run's own files and keeps the user's plot
    plot = hashlib.sha256((run / "curves.png").read_bytes()).hexdigest()
    r = CliRunner().invoke(cli, ["train", str(ref_perturb.pstore), "--out", str(run), "--overwrite"] + TRAIN)
    assert r.exit_code == 0, r.output
    steps = [json.loads(ln)["step"] for ln in (run / "log.jsonl").read_text().splitlines() if ln.strip()]
    assert 999 not in steps and max(steps) == 2, steps
    assert hashlib.sha256((run / "curves.png").read_bytes()).hexdigest() == plot
    assert "curves.png" in r.stderr  # said what it kept
    assert sorted(os.listdir(run)) == ["best.pt", "config.json", "curves.png", "last.pt", "log.jsonl"]
    import torch

    assert torch.load(run / "last.pt", map_location="cpu", weights_only=True)["step"] == 2


# --------------------------------------------------------------------------- show / plot / synth


def test_plot_and_show_out(run_dir, ref_perturb, tmp_path):
    text = tmp_path / "curves.png"
    text.write_text("my notes, not an image\n")
    before = _state(text)
    msg = _refused(["plot", run_dir, "--out", text], tmp_path, str(text), "--out", "--overwrite")
    assert _state(text) == before
    _guard("plot-out-not-png", "--out is an existing file that is not a PNG", "hoi plot RUN --out curves.png", msg,
           "the file's bytes")
    folder = tmp_path / "figs.png"
    (folder / "a").mkdir(parents=True)
    before = _state(folder)
    msg = _refused(["plot", run_dir, "--out", folder, "--overwrite"], tmp_path, str(folder), "--out", "folder")
    assert _state(folder) == before
    _guard("plot-out-folder", "--out is a folder, with --overwrite", "hoi plot RUN --out figs.png --overwrite", msg,
           "every file of the folder")
    real = tmp_path / "real.png"
    real.write_bytes(b"\x89PNG\r\n\x1a\nuser image")
    link = tmp_path / "page.html"
    link.symlink_to(real)
    before = (_state(link), _state(real))
    msg = _refused(["show", ref_perturb.pstore, "--sequence", "s1/x", "--out", link, "--overwrite"], tmp_path,
                   str(link), "--out", "symbolic link")
    assert (_state(link), _state(real)) == before
    _guard("show-out-link", "--out is a symbolic link, with --overwrite",
           "hoi show STORE --sequence S --out page.html --overwrite", msg, "the link and its target's bytes")
    # a PNG hoi may regenerate: replaced (the normal use, `make demo` reruns)
    png = tmp_path / "again.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\nan older render")
    r = CliRunner().invoke(cli, ["plot", str(run_dir), "--out", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes().startswith(b"\x89PNG") and b"an older render" not in png.read_bytes()


def test_synth_out_foreign_folder(tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    (out / "grab").mkdir()
    (out / "grab" / "mine.npz").write_bytes(b"PK user data")
    before = _state(out)
    msg = _refused(["synth", "grab", out], tmp_path, str(out), "OUT", "hoi-synthetic.json")
    assert _state(out) == before
    _guard("synth-out-foreign-folder", "OUT is a non-empty folder that is not a synthetic root",
           "hoi synth grab data", msg, "every file of the folder")
