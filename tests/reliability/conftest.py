"""Fixtures of the reliability suite (kills, hostile input, readers during writes)."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import pytest

from relharness import PREP, RECORD, ForkServer, timed


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session, exitstatus):
    """docs/reliability.md is checked (or written) at the end of a green run that ran the whole
    reliability suite, whatever the order of its tests (tests/reliability/make_doc.py)."""
    if exitstatus != 0 or session.testsfailed:
        return  # a failed test recorded nothing: the doc would differ for that alone
    from make_doc import check_doc, missing_from

    if missing_from(RECORD):
        return  # not the whole suite in this run
    stale = check_doc(RECORD)
    if stale:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.ensure_newline()
            reporter.write_line(f"FAILED: {stale}", red=True)
        session.exitstatus = 1


@pytest.fixture(scope="session")
def fork(tmp_path_factory):
    """A fork server: ``hoi`` commands in real child processes without re-importing torch each time."""
    server = ForkServer(tmp_path_factory.mktemp("forkserver"))
    yield server
    server.close()


@pytest.fixture(scope="session")
def ref(grab_root, tmp_path_factory):
    """Where the uninterrupted, timed reference runs go (each built by the fixture of its command)."""
    d = tmp_path_factory.mktemp("kill-ref")
    return SimpleNamespace(dir=d, time={}, overhead={}, grab_root=grab_root)


@pytest.fixture(scope="session")
def ref_grab(fork, ref):
    ref.store = ref.dir / "grab.zarr"
    ref.prep_grab = ["prepare", "grab", ref.grab_root, "--mano", ref.grab_root / "mano"] + PREP
    timed(fork, ref, "prepare grab", ref.prep_grab + ["--out", ref.store], ref.store)
    return ref


@pytest.fixture(scope="session")
def ref_perturb(fork, ref_grab):
    ref = ref_grab
    ref.pstore = ref.dir / "perturbed.zarr"
    shutil.copytree(ref.store, ref.pstore)
    ref.perturb = ["perturb", ref.pstore, "--mode", "balanced", "--workers", "0", "--quiet"]
    timed(fork, ref, "perturb", ref.perturb, ref.pstore)
    return ref
