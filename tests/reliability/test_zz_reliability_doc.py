"""docs/reliability.md is what the suite produces now (runs last: the name sorts after the others)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from make_doc import DOC, render
from relharness import GUARD_GROUPS, RECORD

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import make_bad_corpus  # noqa: E402

KILLED = {"prepare grab", "prepare ho3d", "perturb", "train", "refine", "prepare grab (dask worker)"}


def test_reliability_doc_is_current(request):
    if request.session.testsfailed:  # a failed test recorded nothing: the doc would differ for that alone
        pytest.skip(f"{request.session.testsfailed} test(s) failed before; the doc is checked on a green run")
    want_cases = {c.id for c, _ in make_bad_corpus.all_cases()}
    missing = sorted(want_cases - set(RECORD["cases"])) + sorted(KILLED - set(RECORD["kills"]))
    missing += sorted(set(GUARD_GROUPS) - {g["group"] for g in RECORD["guards"].values()})
    if missing or not any(k.startswith("damaged-") for k in RECORD["cases"]):
        pytest.skip(f"not the whole reliability suite in this run (missing {missing[:4]}...)")
    text = render(RECORD)
    if os.environ.get("HOI_WRITE_RELIABILITY_DOC"):
        DOC.write_text(text)
        return
    assert DOC.exists() and DOC.read_text() == text, (
        "docs/reliability.md differs from what the reliability suite produces now: "
        "run python tests/reliability/make_doc.py")
