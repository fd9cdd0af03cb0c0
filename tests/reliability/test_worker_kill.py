"""A dask worker SIGKILLed mid-task on a real local cluster: its task is retried elsewhere, no
frame is lost or written twice.

The cluster (two single-threaded worker processes under nannies) belongs to the test;
``hoi prepare grab --scheduler ADDRESS`` runs against it in a child process. While it
runs, the test finds a worker executing a prepare task and SIGKILLs it, a few times;
the nanny restarts the worker and the scheduler reruns the task. The store must equal
the one prepared in-process without dask (file by file).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time

import numpy as np
import pytest
import zarr

from relharness import RECORD, diff_digests, store_digest

pytestmark = pytest.mark.slow

KILLS = 2


def _executing(dask_worker):
    return [str(ts.key) for ts in dask_worker.state.executing]


def test_worker_killed_mid_task_is_retried(fork, grab_root, store, tmp_path):
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.CRITICAL, env={"OMP_NUM_THREADS": "1"})
    client = Client(cluster)
    killed: list[str] = []
    try:
        client.wait_for_workers(2, timeout=120)
        out = tmp_path / "dask.zarr"
        argv = ["prepare", "grab", grab_root, "--mano", grab_root / "mano", "--out", out, "--scheduler",
                cluster.scheduler_address, "--quiet"]
        box = {}
        runner = threading.Thread(target=lambda: box.update(run=fork.run(argv, timeout=400)), daemon=True)
        runner.start()
        deadline = time.monotonic() + 300
        while runner.is_alive() and len(killed) < KILLS and time.monotonic() < deadline:
            try:
                busy = {w: keys for w, keys in client.run(_executing).items()
                        if any(k.startswith("hoi-prepare-") for k in keys)}
                pids = client.run(os.getpid)
            except Exception:  # a worker is restarting
                time.sleep(0.2)
                continue
            victim = next((w for w in busy if w in pids and busy[w][0] not in killed), None)
            if victim is None:
                time.sleep(0.05)
                continue
            time.sleep(0.1)  # well inside the task (a file takes ~0.3-1 s)
            os.kill(pids[victim], signal.SIGKILL)
            killed.append(busy[victim][0])
            time.sleep(0.2)  # the loop waits out the restart (client.run fails meanwhile)
        runner.join(timeout=400)
        run = box["run"]
        assert run.rc == 0, run.stderr[-3000:]
    finally:
        client.close()
        cluster.close()
    assert len(killed) == KILLS, f"killed {killed}: the run ended before {KILLS} workers could be killed mid-task"
    bad = diff_digests(store_digest(out), store_digest(store))
    assert not bad, f"{len(bad)} files differ from the store prepared without dask, e.g. {bad[:5]}"
    g = zarr.open_group(str(out), mode="r")
    for split in ("train", "val", "test"):  # and, spelled out: each sequence's frames once, in order
        seq, sf = g[split]["frame/sequence"][:], g[split]["frame/source_frame"][:]
        for row in np.unique(seq):
            assert np.all(np.diff(sf[seq == row]) > 0)
    RECORD["kills"]["prepare grab (dask worker)"] = {"command": "prepare grab --scheduler (a worker process)",
                                                     "kills": len(killed), "runs": 1, "invocations": 1,
                                                     "first_point": None, "last_point": None}
