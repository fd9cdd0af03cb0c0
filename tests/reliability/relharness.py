"""Shared pieces of the reliability suite: the fork-server client, store digests, the kill
loop and the record the docs generator reads (docs/reliability.md)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

#: What the tests found, rendered into docs/reliability.md at the end of the session (conftest.py, make_doc.py).
#: ``cases``: bad-input case id -> {group, case, command, message}; ``kills``: command -> counts.
RECORD: dict[str, dict] = {"cases": {}, "kills": {}, "extra": {}, "guards": {}}

#: The groups of ``RECORD["guards"]``, in the order docs/reliability.md shows them.
GUARD_GROUPS = ("dask", "data loss", "silent wrong results", "limits and messages")


def record_guard(case_id: str, *, group: str, what: str, command: str, message: str, kept: str = "-") -> None:
    """Record one refused input or protected file for docs/reliability.md.

    ``group``: one of GUARD_GROUPS; ``what``: the input, in a few words; ``command``: the
    ``hoi ...`` line run (paths shortened); ``message``: the one stderr line it got, with
    temporary paths replaced by ``<tmp>``; ``kept``: what the test proved unchanged.
    """
    assert group in GUARD_GROUPS, group
    RECORD["guards"][case_id] = {"group": group, "what": what, "command": command, "message": message,
                                 "kept": kept}

#: zarr.json attributes that hold wall-clock measurements (they differ between two
#: uninterrupted runs too); every other byte of a store must match.
VOLATILE_ATTRS = {"network_s_per_30_frames", "post_opt_s_per_30_frames"}


#: options of every kill-test prepare: chunks of 32 frames (many flushes), 2,000 object points
PREP = ["--workers", "0", "--quiet", "--chunk", "32", "--points", "2000"]


# --------------------------------------------------------------------------- the fork server


@dataclass
class Run:
    argv: list
    rc: int
    killed: bool
    elapsed: float
    stdout: str
    stderr: str
    timed_out: bool = False


def _read(path: Path) -> str:
    # a child killed within microseconds of its fork has not opened its output yet
    return path.read_text(errors="replace") if path.exists() else ""


class ForkServer:
    """Client of tests/reliability/forkserver.py: run ``hoi ARGV`` in a forked child, kill it on time."""

    def __init__(self, workdir: Path):
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
        self.proc = subprocess.Popen([sys.executable, str(HERE / "forkserver.py")], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=str(ROOT))
        ready = json.loads(self.proc.stdout.readline() or "{}")
        if not ready.get("ready"):
            raise RuntimeError("fork server did not start")
        self.n = 0

    def run(self, argv: list, kill_after: float | None = None, timeout: float = 300, env: dict | None = None) -> Run:
        self.n += 1
        out, err = self.workdir / f"{self.n}.out", self.workdir / f"{self.n}.err"
        req = {"argv": [str(a) for a in argv], "kill_after": kill_after, "timeout": timeout, "stdout": str(out),
               "stderr": str(err), "env": env or {}}
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        reply = json.loads(self.proc.stdout.readline())
        if "error" in reply:
            raise RuntimeError(f"fork server: {reply['error']}")
        run = Run(argv=req["argv"], rc=reply["rc"], killed=reply["killed"], elapsed=reply["elapsed"],
                  stdout=_read(out), stderr=_read(err),
                  timed_out=reply.get("timed_out", False))
        if run.timed_out:
            raise AssertionError(f"hoi {' '.join(run.argv)}: still running after {timeout} s\n{run.stderr[-2000:]}")
        return run

    def ok(self, argv: list, **kw) -> Run:
        """Run to completion; fail the test (with the command's stderr) unless it exits 0."""
        run = self.run(argv, **kw)
        assert run.rc == 0, f"hoi {' '.join(run.argv)} -> {run.rc}\n{run.stdout[-2000:]}\n{run.stderr[-3000:]}"
        return run

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        except Exception:  # pragma: no cover
            self.proc.kill()


# --------------------------------------------------------------------------- digests


def _scrub(obj):
    if isinstance(obj, dict):
        return {k: _scrub(v) for k, v in obj.items() if k not in VOLATILE_ATTRS}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    return obj


def store_digest(path: Path, under: str = "") -> dict[str, str]:
    """sha256 of every file of a store (or of its sub-folder ``under``).

    ``zarr.json`` files are compared as JSON without :data:`VOLATILE_ATTRS`; zarr's
    ``*.partial`` temp files (what a kill during an atomic write leaves) are listed
    separately by :func:`leftovers`, not here.
    """
    base = Path(path)
    top = base / under if under else base
    out = {}
    if not top.exists():
        return out
    for p in sorted(top.rglob("*")):
        if not p.is_file() or p.name.endswith(".partial"):
            continue
        data = p.read_bytes()
        if p.name == "zarr.json":
            data = json.dumps(_scrub(json.loads(data)), sort_keys=True).encode()
        out[str(p.relative_to(base))] = hashlib.sha256(data).hexdigest()
    return out


def leftovers(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in Path(path).rglob("*.partial"))


def array_dirs(path: Path, under: str = "") -> list[str]:
    """Relative folders of every Zarr array below ``under``."""
    base = Path(path)
    top = base / under if under else base
    out = []
    for meta in sorted(top.rglob("zarr.json")):
        try:
            if json.loads(meta.read_text()).get("node_type") == "array":
                out.append(str(meta.parent.relative_to(base)))
        except ValueError:
            out.append(str(meta.parent.relative_to(base)))
    return out


def diff_digests(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [k for k in keys if a.get(k) != b.get(k)]


def assert_same_arrays(got: Path, want: Path, under: str = "") -> None:
    """Every array under ``under`` equal file by file (chunks byte-for-byte, metadata as JSON)."""
    wd = store_digest(want, under)
    gd = store_digest(got, under)
    arrays = array_dirs(want, under)
    wa = {k: v for k, v in wd.items() if any(k == a + "/zarr.json" or k.startswith(a + "/c/") for a in arrays)}
    ga = {k: v for k, v in gd.items() if k in wa or any(k.startswith(a + "/") for a in arrays)}
    bad = diff_digests(ga, wa)
    assert not bad, f"{got}: {len(bad)} array files differ from the uninterrupted run, e.g. {bad[:5]}"


def hash_tree(path: Path) -> dict[str, str]:
    """sha256 of every file under ``path`` (inputs that a command must leave alone)."""
    path = Path(path)
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------- the kill loop


@dataclass
class KillReport:
    command: str
    per_run: int = 0
    kills: int = 0
    runs: int = 0
    invocations: int = 0
    points: list = field(default_factory=list)  # planned kill points, fraction of the uninterrupted run
    wall_s: float = 0.0

    def to_record(self) -> dict:
        pts = sorted(self.points)
        return {"command": self.command, "kills": self.kills, "per_run": self.per_run, "runs": self.runs,
                "invocations": self.invocations,
                "first_point": round(pts[0], 2) if pts else None, "last_point": round(pts[-1], 2) if pts else None}


def kill_resume(server: ForkServer, *, command: str, fresh: list, resume: list, duration: float, overhead: float,
                reset: Callable[[], None], after_kill: Callable[[int], None], after_run: Callable[[], None],
                kills: int = 21, per_run: int = 7, seed: int = 0, max_wall: float = 240.0,
                max_runs: int = 6) -> KillReport:
    """SIGKILL ``hoi FRESH`` at seeded moments, rerun ``hoi RESUME`` after each kill, until done.

    Each run plans ``per_run`` kill points spread over the uninterrupted run's
    ``duration`` (sorted uniform fractions); every resumed process is killed after the
    gap to the next point plus a part of the restart ``overhead`` (the time a resume
    spends before it makes progress), so kills land in setup, in writes and in
    finalisation alike. A run that finishes before its next kill point ends the run (the
    rest of its points move to the next run). ``after_kill(n)`` checks the state a kill
    left; ``after_run()`` compares the finished output with the uninterrupted one;
    ``reset()`` clears the output before each run. Bounded by ``max_runs`` and ``max_wall``.
    """
    rng = np.random.default_rng(seed)
    rep = KillReport(command, per_run=per_run)
    t0 = time.monotonic()
    while rep.kills < kills:
        assert rep.runs < max_runs, f"{command}: {rep.kills} kills after {rep.runs} runs (wanted {kills})"
        assert time.monotonic() - t0 < max_wall, f"{command}: {rep.kills} kills in {max_wall:.0f} s (wanted {kills})"
        reset()
        k = min(per_run, kills - rep.kills)
        fracs = np.sort(rng.uniform(0.0, 1.0, k))
        gaps = np.diff(np.r_[0.0, fracs]) * duration
        argv = fresh
        run = None
        for frac, gap in zip(fracs, gaps):
            delay = float(gap + overhead * rng.uniform(0.0, 1.0))
            run = server.run(argv, kill_after=delay)
            rep.invocations += 1
            if not run.killed:
                break
            rep.kills += 1
            rep.points.append(float(frac))
            after_kill(rep.kills)
            argv = resume
            run = None
        if run is None:
            run = server.run(resume)
            rep.invocations += 1
        assert run.rc == 0, (f"hoi {' '.join(run.argv)} -> {run.rc} after {rep.kills} kills\n"
                             f"{run.stdout[-2000:]}\n{run.stderr[-3000:]}")
        after_run()
        rep.runs += 1
    rep.wall_s = time.monotonic() - t0
    return rep


def timed(fork, ref, command, argv, reference):
    """Run ``argv`` uninterrupted (its duration), then once more with --resume: a resume of a
    finished run changes nothing (and its duration is the restart overhead)."""
    ref.time[command] = fork.ok(argv).elapsed
    before = store_digest(reference) if reference.suffix == ".zarr" else None
    ref.overhead[command] = fork.ok(argv + ["--resume"]).elapsed
    if before is not None:
        assert store_digest(reference) == before, f"{command} --resume changed a finished store"
    RECORD["extra"].setdefault("kill_reference_s", {})[command] = round(ref.time[command], 1)
    RECORD["extra"].setdefault("kill_overhead_s", {})[command] = round(ref.overhead[command], 2)


# --------------------------------------------------------------------------- one-line errors


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip()]
