"""Every case of the bad and hostile input corpus (tests/data/make_bad_corpus.py), through the CLI.

Each case must: exit non-zero; print exactly one line on stderr, ``error: ...``, naming
the file and the field; print no traceback; leave every file that existed before
unchanged (a store it started is left incomplete, refused by readers); run no code from
the file (the hostile payloads would create ``PWNED``). A sequence-level case must also
be skipped, and listed with its message, under ``--skip-bad``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli import cli
from relharness import RECORD, error_lines, hash_tree, record_guard

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import make_bad_corpus as corpus_mod  # noqa: E402

CASES = [c for c, _ in corpus_mod.all_cases()]


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("bad")
    corpus_mod.build(out)
    return out


def _normalise(text: str, case_dir: Path) -> str:
    return text.replace(str(case_dir), "<case>")


def _out_store(case_dir: Path) -> Path:
    return case_dir / "out.zarr"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused(corpus, case):
    d = corpus / case.id
    marker = d / "PWNED"
    before = hash_tree(d)
    r = CliRunner().invoke(cli, case.argv(d))
    assert r.exit_code not in (0, None), f"{case.id}: accepted\n{r.output}"
    assert "Traceback" not in r.output, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, f"{case.id}: expected one line on stderr, got:\n{r.stderr}"
    line = lines[0]
    assert line.startswith("error: "), f"{case.id}: not a hoi error line: {line}"
    assert str(d / case.file) in line, f"{case.id}: the message does not name {case.file}: {line}"
    after_file = line.split(str(d / case.file), 1)[1]
    assert case.field in after_file, f"{case.id}: the message does not name the field {case.field!r}: {line}"
    after = hash_tree(d)
    changed = [k for k in before if after.get(k) != before[k]]
    assert not changed, f"{case.id}: files changed by a refused command: {changed[:5]}"
    new = [k for k in after if k not in before and not k.startswith(("out.zarr", "run/"))]
    assert not new, f"{case.id}: files created outside the output: {new[:5]}"
    assert not marker.exists(), f"{case.id}: code from the file ran"
    if _out_store(d).exists():  # a prepare that started: its store is refused by readers
        r2 = CliRunner().invoke(cli, ["inspect", str(_out_store(d))])
        assert r2.exit_code != 0 and "hoi.complete" in r2.stderr, r2.output
    skipped = None
    if case.skip_bad:
        r3 = CliRunner().invoke(cli, case.argv(d) + ["--skip-bad", "--overwrite"])
        assert r3.exit_code == 0, f"{case.id}: --skip-bad did not finish\n{r3.output}"
        assert "Traceback" not in r3.output
        info = json.loads(CliRunner().invoke(cli, ["inspect", str(_out_store(d)), "--json"]).stdout)
        errors = [s["error"] for s in info["skipped"]]
        assert line[len("error: "):] in errors, f"{case.id}: not listed as skipped: {info['skipped']}"
        assert not marker.exists()
        skipped = "skipped, listed in hoi.skipped"
    RECORD["cases"][case.id] = {"group": case.group, "what": case.what, "command": f"hoi {case.command}",
                                "message": _normalise(line, d), "skip_bad": skipped}


# --------------------------------------------------------------------------- the default --workers

#: Cases run once more under the default --workers (a local dask cluster), one per kind of
#: failure: an unreadable archive, a shape, a path escaping the root, a zip bomb, a hostile
#: pickle and a non-mesh in GRAB, a NaN and a hostile pickle in HO3D, a damaged store for
#: perturb. A cluster costs ~4-5 s per command on 2 cores (worker start and imports), so all
#: 51 cases with --workers would add ~4 min; HOI_BAD_ALL_WORKERS=1 runs them all.
DASK_CASE_IDS = ("grab-truncated", "grab-shape-pose", "grab-vtemp-escape", "grab-zip-bomb", "grab-hostile-member",
                 "grab-object-mesh-not-a-mesh", "ho3d-handpose-nan", "ho3d-foreign-class",
                 "store-missing-array-perturb")
DASK_CASES = [c for c in CASES if "--workers" in c.args
              and (os.environ.get("HOI_BAD_ALL_WORKERS") == "1" or c.id in DASK_CASE_IDS)]
#: ... of which this one also goes through --skip-bad on the cluster (the skip path of run_in_order)
DASK_SKIP_ID = "grab-hostile-member"


def _default_workers(argv: list[str], out: Path) -> list[str]:
    """``argv`` without ``--workers 0`` and with ``--out`` moved to ``out`` (the case's own
    out.zarr may hold the --workers 0 run's incomplete store)."""
    i = argv.index("--workers")
    argv = argv[:i] + argv[i + 2:]
    if "--out" in argv:
        argv[argv.index("--out") + 1] = str(out)
    return argv


@pytest.mark.parametrize("case", DASK_CASES, ids=[c.id for c in DASK_CASES])
def test_bad_input_is_refused_with_default_workers(corpus, case, fork, tmp_path):
    """The same case under the default --workers, in a real process (the workers' stderr is
    its stderr): the same single line as with --workers 0, no dask log, no traceback."""
    d = corpus / case.id
    before = {k: v for k, v in hash_tree(d).items() if not k.startswith(("out.zarr", "run/"))}
    ref = CliRunner().invoke(cli, _default_workers(case.argv(d), tmp_path / "ref.zarr") + ["--workers", "0"])
    want = [ln for ln in ref.stderr.splitlines() if ln.strip()]
    assert len(want) == 1 and want[0].startswith("error: "), ref.output
    run = fork.run(_default_workers(case.argv(d), tmp_path / "out.zarr"))
    assert run.rc not in (0, None), f"{case.id}: accepted\n{run.stderr[-3000:]}"
    assert "Traceback" not in run.stderr, run.stderr[-3000:]
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert lines == want, f"{case.id}: with the default workers, stderr is not the one line {want}:\n{run.stderr[-3000:]}"
    after = {k: v for k, v in hash_tree(d).items() if not k.startswith(("out.zarr", "run/"))}
    assert after == before, f"{case.id}: files changed: {[k for k in before if after.get(k) != before[k]][:5]}"
    assert not (d / "PWNED").exists(), f"{case.id}: code from the file ran"
    if case.id == DASK_SKIP_ID:
        out = tmp_path / "skip.zarr"
        r = fork.run(_default_workers(case.argv(d), out) + ["--skip-bad"])
        assert r.rc == 0 and error_lines(r.stderr) == [], f"{case.id}: --skip-bad on the cluster\n{r.stderr[-3000:]}"
        info = json.loads(CliRunner().invoke(cli, ["inspect", str(out), "--json"]).stdout)
        assert want[0][len("error: "):] in [s["error"] for s in info["skipped"]], info["skipped"]
        assert not (d / "PWNED").exists()
    if case.id in DASK_CASE_IDS:
        record_guard(f"dask-{case.id}", group="dask", what=f"{case.what}, default --workers",
                     command=f"hoi {case.command} (default --workers)", message=_normalise(lines[0], d),
                     kept="the input files (hashes); the same one line as --workers 0, no worker log"
                          + ("; --skip-bad on the cluster skips and lists it" if case.id == DASK_SKIP_ID else ""))
