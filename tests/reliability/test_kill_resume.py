"""SIGKILL at seeded moments during every long command, then ``--resume`` until it finishes.

Each command first runs uninterrupted (timed: its duration spreads the kill points, and
its output is the reference). Then, in a loop bounded in runs and wall time, the
command is killed at >= 20 points spread over its run (several kill-resume cycles per
run) and resumed; after every kill the state on disk must not claim more than it holds
(a store or view marked complete has every array equal to the reference; checkpoints
load), and every finished run must equal the reference: stores file by file (array
chunks byte-for-byte), checkpoints in step, weights, optimiser and RNG state.
"""

from __future__ import annotations

import shutil
import zlib
from pathlib import Path

import pytest

from relharness import PREP, RECORD, assert_same_arrays, diff_digests, kill_resume, leftovers, store_digest, timed

pytestmark = pytest.mark.slow

KILLS = 21      # kill points per command (>= 20)
PER_RUN = 11    # of them in one run (kill, resume, kill again later, ...): 2 runs
TRAIN = ["--view", "perturbed/balanced", "--preset", "tiny", "--steps", "6", "--batch-size", "2", "--val-every", "2",
         "--log-every", "1", "--quiet"]
REFINE = ["--view", "perturbed/balanced", "--split", "test", "--name", "k", "--iterations", "5", "--quiet"]


def _rm_store(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
    for p in path.parent.glob(path.name + ".hoi-ledger*"):
        p.unlink()


def _ledgers(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.glob(path.name + ".hoi-ledger*"))


def _assert_same_store(got: Path, want: Path) -> None:
    bad = diff_digests(store_digest(got), store_digest(want))
    assert not bad, f"{got}: {len(bad)} files differ from the uninterrupted run, e.g. {bad[:6]}"
    assert leftovers(got) == [], f"{got}: temp files of interrupted writes left behind: {leftovers(got)[:5]}"
    assert _ledgers(got) == [], f"{got}: ledger left after completion: {_ledgers(got)}"
    beside = sorted(p.name for p in got.parent.glob(got.name + ".*"))  # replacement debris, temp files
    assert beside == [], f"{got}: left beside the store after completion: {beside}"


def _hoi_state(path: Path):
    """(complete?, error message): what a reader is told about a store after a kill."""
    from hoidata.errors import StoreError
    from hoidata.store import open_group

    try:
        open_group(path)
        return True, None
    except StoreError as err:
        return False, str(err)


@pytest.fixture(scope="module")
def ref_ho3d(fork, ref):
    from pipelines.synth import synth_ho3d

    ref.ho3d_root = ref.dir / "ho3d"
    synth_ho3d(ref.ho3d_root, sequences=4, frames=200, seed=0)
    ref.ho3d_store = ref.dir / "ho3d.zarr"
    ref.prep_ho3d = ["prepare", "ho3d", ref.ho3d_root, "--mano", ref.ho3d_root / "mano", "--models",
                     ref.ho3d_root / "models"] + PREP
    timed(fork, ref, "prepare ho3d", ref.prep_ho3d + ["--out", ref.ho3d_store], ref.ho3d_store)
    return ref


@pytest.fixture(scope="module")
def ref_train(fork, ref_perturb):
    ref = ref_perturb
    ref.run = ref.dir / "run"
    timed(fork, ref, "train", ["train", ref.pstore, "--out", ref.run] + TRAIN, ref.run)
    return ref


@pytest.fixture(scope="module")
def ref_refine(fork, ref_train):
    ref = ref_train
    ref.rstore = ref.dir / "refined.zarr"
    shutil.copytree(ref.pstore, ref.rstore)
    ref.refine = ["refine", ref.rstore, "--checkpoint", ref.run / "best.pt"] + REFINE
    timed(fork, ref, "refine", ref.refine, ref.rstore)
    return ref


def _record(rep) -> None:
    RECORD["kills"][rep.command] = rep.to_record()
    print(f"\n{rep.command}: {rep.kills} kills, {rep.runs} runs, {rep.invocations} processes, {rep.wall_s:.1f} s")
    assert rep.kills >= 20


def _store_loop(fork, ref, command, out, fresh, reference, *, copy_from=None, view_dirs=()):
    """Kill loop for a command that writes a store (or views of one) in place."""

    def reset():
        _rm_store(out)
        if copy_from is not None:
            shutil.copytree(copy_from, out)

    def after_kill(n):
        if not view_dirs:
            complete, err = _hoi_state(out) if out.exists() else (False, "no store yet")
            if complete:
                assert_same_arrays(out, reference)
            else:
                assert "being written" in err or "incomplete" in err or "no store" in err or "not a" in err, err
        else:
            import zarr

            g = zarr.open_group(str(out), mode="r", use_consolidated=False)
            for vd in view_dirs:
                split, view = vd.split("/", 1)
                if view in g[split] and g[split][view].attrs.get("complete"):
                    assert_same_arrays(out, reference, under=vd)

    rep = kill_resume(fork, command=command, fresh=fresh, resume=fresh + ["--resume"], duration=ref.time[command],
                      overhead=ref.overhead[command], reset=reset, after_kill=after_kill,
                      after_run=lambda: _assert_same_store(out, reference), kills=KILLS, per_run=PER_RUN,
                      seed=zlib.crc32(command.encode()))
    _record(rep)


def test_prepare_grab_survives_kills(fork, ref_grab, tmp_path):
    ref = ref_grab
    out = tmp_path / "k.zarr"
    _store_loop(fork, ref, "prepare grab", out, ref.prep_grab + ["--out", out], ref.store)


def test_prepare_ho3d_survives_kills(fork, ref_ho3d, tmp_path):
    ref = ref_ho3d
    out = tmp_path / "k.zarr"
    _store_loop(fork, ref, "prepare ho3d", out, ref.prep_ho3d + ["--out", out], ref.ho3d_store)


def test_perturb_survives_kills(fork, ref_perturb, tmp_path):
    ref = ref_perturb
    out = tmp_path / "p.zarr"
    fresh = ["perturb", out] + ref.perturb[2:]
    _store_loop(fork, ref, "perturb", out, fresh, ref.pstore, copy_from=ref.store,
                view_dirs=[f"{s}/perturbed/balanced" for s in ("train", "val", "test")])


def test_refine_survives_kills(fork, ref_refine, tmp_path):
    ref = ref_refine
    out = tmp_path / "r.zarr"
    fresh = ["refine", out] + ref.refine[2:]
    _store_loop(fork, ref, "refine", out, fresh, ref.rstore, copy_from=ref.pstore,
                view_dirs=["test/predictions/k", "test/predictions/k-coarse"])


def _same_checkpoint(a: Path, b: Path) -> None:
    import torch

    from hstnet.checkpoint import load_checkpoint

    x, y = load_checkpoint(a), load_checkpoint(b)
    for key in ("step", "epoch", "batch_in_epoch", "best_val", "model_name", "model_config"):
        assert x[key] == y[key], (a.name, key, x[key], y[key])
    assert {**x["train_config"], "out": None} == {**y["train_config"], "out": None}
    assert torch.equal(x["rng_torch"], y["rng_torch"]), f"{a}: RNG state differs"
    for k in y["model"]:
        assert torch.equal(x["model"][k], y["model"][k]), f"{a}: weight {k} differs"
    xs, ys = x["optimizer"]["state"], y["optimizer"]["state"]
    assert xs.keys() == ys.keys()
    for k in ys:
        for name, v in ys[k].items():
            assert torch.equal(xs[k][name], v), f"{a}: optimiser state {k}.{name} differs"


def test_train_survives_kills(fork, ref_train, tmp_path):
    ref = ref_train
    from hstnet.checkpoint import load_checkpoint

    out = tmp_path / "run"
    fresh = ["train", ref.pstore, "--out", out] + TRAIN

    def reset():
        shutil.rmtree(out, ignore_errors=True)

    def after_kill(n):
        for name in ("last.pt", "best.pt"):
            if (out / name).exists():
                load_checkpoint(out / name)  # written atomically: never a torn file

    def after_run():
        for name in ("last.pt", "best.pt"):
            _same_checkpoint(out / name, ref.run / name)
        import json

        steps = [json.loads(ln)["step"] for ln in (out / "log.jsonl").read_text().splitlines()
                 if "loss" in json.loads(ln)]
        assert steps == list(range(1, 7)), f"log.jsonl steps after kills: {steps}"

    rep = kill_resume(fork, command="train", fresh=fresh, resume=fresh + ["--resume"], duration=ref.time["train"],
                      overhead=ref.overhead["train"], reset=reset, after_kill=after_kill, after_run=after_run,
                      kills=KILLS, per_run=PER_RUN, seed=5)
    _record(rep)


# --------------------------------------------------------------------------- temp files of killed writes
# A kill between a temp file's write and its rename is one moment among many for the loops
# above; here it is planted on purpose, so every command is checked at exactly that moment.

_TORN = '{"params_hash": "torn'  # what a ledger write cut short leaves


def _plant_partials(store: Path, *groups: str) -> None:
    """zarr's temp files (``zarr.<32 hex>.partial``) as a kill while writing group metadata leaves them."""
    for i, g in enumerate(("",) + groups):
        (store / g / f"zarr.{i:032x}.partial").write_text('{"zarr_format": 3, "node_')


def _siblings(path: Path) -> list[str]:
    """What lies beside a store and belongs to it (ledgers, their temp files, replacement debris)."""
    return sorted(p.name for p in path.parent.glob(path.name + ".*"))


#: command -> (its reference fixture, the store it finished, its argv for a store OUT,
#: its ledger's name, the groups whose metadata it writes)
_WRITERS = {
    "prepare grab": ("ref_grab", "store", lambda r, out: r.prep_grab + ["--out", out], "hoi-ledger.json", ("test",)),
    "perturb": ("ref_perturb", "pstore", lambda r, out: ["perturb", out] + r.perturb[2:],
                "hoi-ledger-perturbed-balanced.json", ("test", "test/perturbed")),
    "refine": ("ref_refine", "rstore", lambda r, out: ["refine", out] + r.refine[2:],
               "hoi-ledger-refine-test-k.json", ("test", "test/predictions")),
}


@pytest.mark.parametrize("how", ["--resume", "--overwrite"])
@pytest.mark.parametrize("command", list(_WRITERS))
def test_no_temp_files_of_a_killed_run_are_left(request, fork, tmp_path, command, how):
    fixture, finished, argv, ledger, groups = _WRITERS[command]
    ref = request.getfixturevalue(fixture)
    out = tmp_path / "s.zarr"
    shutil.copytree(getattr(ref, finished), out)
    (tmp_path / f"s.zarr.{ledger}.tmp-999999").write_text(_TORN)
    _plant_partials(out, *groups)
    fork.ok(argv(ref, out) + [how])
    assert _siblings(out) == [], f"left beside the store: {_siblings(out)}"
    _assert_same_store(out, getattr(ref, finished))


def test_train_resume_leaves_no_temp_checkpoint(fork, ref_train, tmp_path):
    ref = ref_train
    out = tmp_path / "run"
    shutil.copytree(ref.run, out)
    (out / "last.pt.tmp").write_bytes(b"PK\x03\x04torn")
    fork.ok(["train", ref.pstore, "--out", out] + TRAIN + ["--resume"])
    assert sorted(p.name for p in out.glob("*.tmp")) == []
    for name in ("last.pt", "best.pt"):
        _same_checkpoint(out / name, ref.run / name)
