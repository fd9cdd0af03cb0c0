"""dask stays off stderr: with the default ``--workers`` (a local cluster) or ``--scheduler``,
a bad input prints the one ``error:`` line and nothing else, and its task runs once (dask would
log "Compute Failed" from every worker and retry it); Ctrl-C on the whole process group prints
one line, exits 130, leaves the store incomplete and ``--resume`` finishes it; the cluster
listens on loopback ports it picked, never on :8787 (the dashboard port) or on all interfaces.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from relharness import ROOT, diff_digests, error_lines, hash_tree, record_guard, store_digest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import make_bad_corpus as corpus_mod  # noqa: E402

pytestmark = pytest.mark.slow

BAD_FILE = "root/grab/s1/camera_takepicture_1.npz"
BAD_FIELD = "rhand.params.transl"
INTERRUPTED = "interrupted: rerun with --resume to continue"


@pytest.fixture(scope="module")
def nan_case(grab_root, tmp_path_factory) -> Path:
    """The session's synthetic GRAB root (hard-linked) with NaN in one sequence's right-hand transl."""
    case = tmp_path_factory.mktemp("dask-quiet") / "nan"
    case.mkdir()
    corpus_mod._link_copy(grab_root, case / "root")
    corpus_mod._edit_npz(BAD_FIELD, corpus_mod._nan_at(3), file=BAD_FILE)(case)
    return case


def _prepare_argv(case: Path, out: Path, *extra) -> list:
    return ["prepare", "grab", case / "root", "--mano", case / "root" / "mano", "--out", out, "--quiet",
            "--points", "500", *extra]


def _one_error_line(run, case: Path) -> str:
    assert run.rc == 2, f"exit {run.rc}\n{run.stderr[-3000:]}"
    assert "Traceback" not in run.stderr, run.stderr[-3000:]
    lines = error_lines(run.stderr)
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{run.stderr[-3000:]}"
    line = lines[0]
    assert line.startswith("error: ") and str(case / BAD_FILE) in line, line
    assert BAD_FIELD in line.split(str(case / BAD_FILE), 1)[1], line
    return line


def test_bad_input_default_workers_one_line(fork, nan_case, tmp_path):
    before = hash_tree(nan_case / "root")
    out = tmp_path / "out.zarr"
    run = fork.run(_prepare_argv(nan_case, out))  # no --workers: a local cluster of the default size
    line = _one_error_line(run, nan_case)
    assert hash_tree(nan_case / "root") == before
    record_guard("dask-default-workers-bad-input", group="dask",
                 what="a bad sequence under the default --workers (a local cluster)",
                 command="hoi prepare grab ROOT --mano M --out S",
                 message=line.replace(str(nan_case), "<tmp>"),
                 kept="the input files (hashes); stderr is that one line, no worker log")


# --------------------------------------------------------------------------- the runner itself


def _count_and_fail(counter: str, i: int) -> int:
    """A task: note that it ran, then fail like a bad input (item 0) or succeed."""
    from hoidata.errors import InputError

    with open(counter, "a") as fh:
        fh.write(f"{i}\n")
    if i == 0:
        raise InputError(counter, "item 0", "bad on purpose")
    return i


def _listening(pids: list[int]) -> list[tuple[int, str, int]]:
    import psutil

    out = []
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except psutil.Error:
            continue
        out += [(pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]
    return out


def test_task_error_runs_once_unlogged_and_no_public_port(tmp_path, capfd):
    """run_in_order on a real local cluster: the failing task ran once (its counter file says
    so), the client raised that very InputError, nothing reached the fds (the workers' stderr is
    this process's); while the cluster was up it listened on 127.0.0.1 only, never on :8787."""
    import psutil

    from hoidata.errors import InputError
    from pipelines.runner import dask_client, run_in_order

    counter = tmp_path / "ran.txt"
    fn = functools.partial(_count_and_fail, str(counter))
    with pytest.raises(InputError) as err:
        with dask_client(2, None) as client:
            me = psutil.Process()
            listening = _listening([me.pid] + [c.pid for c in me.children(recursive=True)])
            list(run_in_order(client, fn, [0, 1, 2]))
    assert str(err.value) == f"{counter}: item 0: bad on purpose"
    ran = counter.read_text().split()
    assert ran.count("0") == 1, f"the failing task ran {ran.count('0')} times: {ran}"
    assert listening, "no listening socket found for the cluster"
    assert all(ip == "127.0.0.1" for _, ip, _ in listening), listening
    assert all(port != 8787 for _, _, port in listening), listening
    captured = capfd.readouterr()
    assert captured.err == "", captured.err[-3000:]


# --------------------------------------------------------------------------- --scheduler


def test_scheduler_bad_input_one_line_and_debug_traceback(fork, nan_case, tmp_path):
    import logging

    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.CRITICAL, env={"OMP_NUM_THREADS": "1"})
    client = Client(cluster)
    try:
        client.wait_for_workers(1, timeout=120)
        argv = _prepare_argv(nan_case, tmp_path / "out.zarr", "--scheduler", cluster.scheduler_address)
        line = _one_error_line(fork.run(argv), nan_case)
        debug = fork.run(["--debug"] + _prepare_argv(nan_case, tmp_path / "debug.zarr", "--scheduler",
                                                     cluster.scheduler_address))
    finally:
        client.close()
        cluster.close()
    assert debug.rc != 0
    # --debug: the worker's traceback down to the reader that refused the file
    assert "Traceback" in debug.stderr and "process_grab_file" in debug.stderr, debug.stderr[-3000:]
    assert "InputError" in debug.stderr and str(nan_case / BAD_FILE) in debug.stderr
    record_guard("dask-scheduler-bad-input", group="dask", what="a bad sequence on an existing --scheduler",
                 command="hoi prepare grab ROOT --mano M --out S --scheduler ADDRESS",
                 message=line.replace(str(nan_case), "<tmp>"),
                 kept="stderr is that one line (--debug: the worker's traceback)")


# --------------------------------------------------------------------------- Ctrl-C


def _files_done(out: Path) -> int:
    from pipelines.ledger import read_ledger

    return (read_ledger(out) or {}).get("done", 0)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def _ctrl_c_as_in_a_terminal() -> None:
    """SIGINT back to its default in the child: a suite started in the background (``cmd &``
    in a script, as CI runners may) inherits it ignored, and so would the command under test,
    which then rightly never sees the Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_on_the_process_group(fork, grab_root, store, tmp_path):
    """SIGINT to the whole process group (what Ctrl-C in a terminal does) mid-prepare with the
    default workers: one line, exit 130, every process of the group gone, the store incomplete
    (readers refuse it), and --resume finishes it equal to the store prepared without dask."""
    from click.testing import CliRunner

    from cli import cli

    import psutil

    out = tmp_path / "ctrlc.zarr"
    argv = ["prepare", "grab", grab_root, "--mano", grab_root / "mano", "--out", out, "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", "import sys, cli; cli.main(sys.argv[1:])", *map(str, argv)],
                            cwd=str(ROOT), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_ctrl_c_as_in_a_terminal)
    try:
        deadline = time.monotonic() + 120
        while _files_done(out) < 1 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, f"prepare ended before it could be interrupted:\n{proc.stderr.read()[-3000:]}"
        assert _files_done(out) >= 1, "prepare did not write a sequence in 120 s"
        me = psutil.Process(proc.pid)
        listening = _listening([proc.pid] + [c.pid for c in me.children(recursive=True)])
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, f"exit {proc.returncode}\n{stderr[-3000:]}"
    assert error_lines(stderr) == [INTERRUPTED], stderr[-3000:]
    deadline = time.monotonic() + 10
    while _group_alive(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _group_alive(proc.pid), "worker processes outlived the interrupted command"
    assert listening and all(ip == "127.0.0.1" and port != 8787 for _, ip, port in listening), listening
    r = CliRunner().invoke(cli, ["inspect", str(out)])
    assert r.exit_code != 0 and "hoi.complete" in r.stderr, r.output
    fork.ok(argv + ["--resume"])
    bad = diff_digests(store_digest(out), store_digest(store))
    assert not bad, f"{len(bad)} files differ from the store prepared without dask, e.g. {bad[:5]}"
    record_guard("dask-ctrl-c", group="dask", what="Ctrl-C (SIGINT to the process group) mid-prepare, default --workers",
                 command="hoi prepare grab ROOT --mano M --out S", message=INTERRUPTED,
                 kept="the store, left incomplete (readers refuse it); --resume finishes it equal to an "
                      "uninterrupted run, file by file; no worker left running")


def test_ctrl_c_line_names_resume_only_where_there_is_one():
    import click

    from cli import _interrupted, cli

    ctx = click.Context(cli)
    assert _interrupted(ctx, ["prepare", "grab", "ROOT", "--out", "S"]) == INTERRUPTED
    assert _interrupted(ctx, ["perturb", "S", "--mode", "balanced"]) == INTERRUPTED
    assert _interrupted(ctx, ["eval", "S", "--view", "perturbed/balanced"]) == "interrupted"
    assert _interrupted(ctx, ["nonsense"]) == "interrupted"
