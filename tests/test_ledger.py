"""pipelines.ledger.Ledger: commits, what a resumed run trusts, options, torn or foreign files."""

from __future__ import annotations

import json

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
