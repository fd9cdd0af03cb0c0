"""pipelines.ledger.Ledger: commits, what a resumed run trusts, options, torn or foreign files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hoidata.errors import StoreError
from pipelines.ledger import Ledger, inject_failure


def test_trusted_keeps_the_steps_wholly_flushed(tmp_path):
    store = tmp_path / "s.zarr"
    led = Ledger(store, "hoi-ledger-x.json")
    led.begin({"a": 1}, ["train", "test"])
    # step 0: 10 train frames; step 1: no frames; step 2: 5 test frames; step 3: 7 more train frames
    led.commit([{"k": 0}], {"train": 10}, {"train": 10, "test": 0})
    led.commit([{"k": 1}], {}, {"train": 10, "test": 0})
    led.commit([{"k": 2}], {"test": 5}, {"train": 10, "test": 0})  # its 5 frames still in memory
    led.commit([{"k": 3}], {"train": 17}, {"train": 10, "test": 5})
    again = Ledger(store, "hoi-ledger-x.json")
    assert again.load() and again.done == 4
    # step 3 needs train 17 > 10 flushed: redone from there; step 2 is now on disk
    assert again.trusted() == 3
    assert [r["k"] for r in again.records] == [0, 1, 2] and [r["step"] for r in again.records] == [0, 1, 2]
    assert again.done == 3 and again.flushed == {"train": 10, "test": 5}


def test_other_options_are_refused(tmp_path):
    led = Ledger(tmp_path / "s.zarr")
    led.begin({"seed": 0})
    again = Ledger(tmp_path / "s.zarr")
    again.load()
    again.check_params({"seed": 0}, "view 'v' was")
    with pytest.raises(StoreError, match=r"s\.zarr: view 'v' was started with other options \(\{'seed': 0\}\)"):
        again.check_params({"seed": 1}, "view 'v' was")


def test_a_torn_or_foreign_file_is_no_ledger(tmp_path):
    path = tmp_path / "s.zarr.hoi-ledger.json"
    path.write_text('{"params_hash": "torn')
    assert not Ledger(tmp_path / "s.zarr").load()
    path.write_text(json.dumps({"params_hash": "x", "files_done": 3, "splits": {}, "skipped": []}))
    assert not Ledger(tmp_path / "s.zarr").load()


def test_remove_takes_the_temp_files_of_killed_writes(tmp_path):
    led = Ledger(tmp_path / "s.zarr")
    led.begin(None)
    (tmp_path / "s.zarr.hoi-ledger.json.tmp-999999").write_text("{")
    led.remove()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_inject_failure_counts_the_commits_of_a_run(tmp_path):
    led = Ledger(tmp_path / "s.zarr")
    led.begin(None)
    with inject_failure(after=2):
        led.commit()
        with pytest.raises(RuntimeError, match="injected failure"):
            led.commit()
    led.commit()  # outside the block: no failure
    again = Ledger(tmp_path / "s.zarr")
    assert again.load() and again.done == 3


def test_a_commit_appends_one_line_and_a_torn_last_line_is_no_step(tmp_path):
    led = Ledger(tmp_path / "s.zarr")
    led.begin({"seed": 0}, ["train"])
    path = tmp_path / "s.zarr.hoi-ledger.json"
    sizes = [path.stat().st_size]
    for k in range(3):
        led.commit([{"k": k, "pad": "x" * 100}], {"train": 10 * (k + 1)}, {"train": 10 * k})
        sizes.append(path.stat().st_size)
    growth = np.diff(sizes)
    assert len(path.read_text().splitlines()) == 4 and growth.max() - growth.min() <= 2  # a line per step
    # a kill mid-append: the torn line is not a step; the next commit writes the file whole again
    with open(path, "a") as fh:
        fh.write('{"records": [{"k": 3')
    again = Ledger(tmp_path / "s.zarr")
    assert again.load() and again.done == 3 and again.flushed == {"train": 20}
    assert [r["k"] for r in again.records] == [0, 1, 2]
    again.commit([{"k": 3}], {"train": 40}, {"train": 40})
    third = Ledger(tmp_path / "s.zarr")
    assert third.load() and third.done == 4 and [r["k"] for r in third.records] == [0, 1, 2, 3]
    assert third.flushed == {"train": 40} and third.state["needs"][3] == {"train": 40}


def test_trusted_steps_are_what_the_file_holds_after_the_next_commit(tmp_path):
    led = Ledger(tmp_path / "s.zarr")
    led.begin(None, ["train"])
    led.commit([{"k": 0}], {"train": 10}, {"train": 10})
    led.commit([{"k": 1}], {"train": 20}, {"train": 10})  # not flushed: forgotten on resume
    again = Ledger(tmp_path / "s.zarr")
    assert again.load() and again.trusted() == 1
    again.commit([{"k": "1 again"}], {"train": 20}, {"train": 20})
    third = Ledger(tmp_path / "s.zarr")
    assert third.load() and third.done == 2 and [r["k"] for r in third.records] == [0, "1 again"]
    assert [r["step"] for r in third.records] == [0, 1] and third.flushed == {"train": 20}


def test_a_ledger_of_the_earlier_form_is_read_and_then_rewritten(tmp_path):
    path = tmp_path / "s.zarr.hoi-ledger.json"
    path.write_text(json.dumps({"params": {"seed": 0}, "done": 1, "needs": [{"train": 5}], "flushed": {"train": 5},
                                "records": [{"k": 0, "step": 0}]}))
    led = Ledger(tmp_path / "s.zarr")
    assert led.load() and led.done == 1 and led.trusted() == 1
    led.commit([{"k": 1}], {"train": 9}, {"train": 9})
    again = Ledger(tmp_path / "s.zarr")
    assert again.load() and again.done == 2 and [r["k"] for r in again.records] == [0, 1]
    assert json.loads(path.read_text().splitlines()[0])["ledger"] == 2
