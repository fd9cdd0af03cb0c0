"""Run one task per item on dask (a local cluster, or an existing scheduler), results in order.

The pipelines consume results in submission order so that what they write does not
depend on the number of workers or on which worker finished first. At most
``window`` tasks are in flight, which bounds memory to a few tasks' results
whatever the dataset size. A task that dies with its worker is retried by dask; an
exception a task raises is not (a bad input fails the same way every time), and dask's own
logging stays off stderr unless ``hoi --debug``.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import multiprocessing
import os
import pickle
import signal
import sys
import traceback
import warnings
from contextlib import contextmanager
from multiprocessing import resource_tracker
from typing import Any, Callable, Iterable, Iterator, Sequence


def default_workers() -> int:
    """Local workers by default: the cores this process may use (at most 8)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS
        n = os.cpu_count() or 1
    return max(1, min(8, n))


@functools.lru_cache(maxsize=1)
def keep_large_allocations() -> bool:
    """Let glibc keep freed large blocks in the heap instead of unmapping them (once per process).

    A GRAB file inflates to ~100-200 MB (mostly its contact labels). With glibc's
    defaults every such array is a fresh mmap: ~1M page faults per dozen files, and the
    kernel zeroing pages was ~45 % of the read time (measured: 12 files read in 4.6 s, of
    which 2.3 s system time, vs 3.2 s and 0.2 s with this). dask's nanny also sets
    ``MALLOC_TRIM_THRESHOLD_=65536`` in workers, which makes it worse. The heap then
    holds the largest working set of one task, not a growing one. Returns False where
    mallopt is not available (not glibc).
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_mmap_threshold, 1 << 30)) and bool(libc.mallopt(m_trim_threshold, 1 << 31))
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False


#: What the process local workers are forked from imports once (its workers have it
#: imported then): torch and smplx for MANO, numba and the compiled loops, zarr, scipy.
WORKER_PRELOAD = ("distributed", "numpy", "scipy.spatial", "torch", "smplx", "numba", "zarr",
                  "hoidata.grab_plan", "hoidata.ho3d_plan", "pipelines.worker_preload")


@contextmanager
def _worker_processes() -> Iterator[None]:
    """How local workers start, for the cluster's lifetime (restarts after a worker death too).

    Forked from a forkserver that imported :data:`WORKER_PRELOAD` once (the first cluster of
    this process starts it, or :func:`prestart_workers` before): a spawned worker imported
    torch, smplx, numba and dask itself, ~3 CPU-s per worker, as much as reading a tenth of
    GRAB on the same cores (docs/benchmarks.md). And with ``MALLOC_ARENA_MAX=1`` (dask's
    ``pre-spawn-environ``, so the forkserver has it): a dask worker runs its tasks in a
    thread, and glibc gives a thread other than the main one its own arena, whose heaps are
    at most 64 MB: a larger block (a GRAB file's contact labels, 60-200 MB) is then always a
    fresh mmap, whatever :func:`keep_large_allocations` says, and every read of a file faults
    its pages in again (measured on 10 GRAB-proportion files: 1.9 s, 0.4 s of it system time
    and 230k page faults, in a thread; 0.8 s and none with one arena, as in the main thread).
    glibc reads the variable when a process starts.
    """
    import dask
    from distributed.utils import get_mp_context  # distributed's config defaults first

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_ARENA_MAX": 1,
                          "distributed.worker.multiprocessing-method": "forkserver"}):

        get_mp_context().set_forkserver_preload(list(WORKER_PRELOAD))  # after dask's own choice
        yield


def _register_distributed_config() -> None:
    """distributed's configuration defaults in ``dask.config`` without importing distributed:
    the YAML file that importing it registers (it does again then: the same values, under
    what the user set)."""
    import importlib.util

    import dask
    import yaml

    spec = importlib.util.find_spec("distributed")
    with open(os.path.join(os.path.dirname(spec.origin), "distributed.yaml")) as fh:
        dask.config.update_defaults(yaml.safe_load(fh))


def prestart_workers(workers: int | None, scheduler: str | None) -> None:
    """Start the forkserver of :func:`_worker_processes` now, when a local cluster will run:
    it imports :data:`WORKER_PRELOAD` (seconds) while this process reads its inputs and sets
    the store up, so the cluster's workers start at once. With the environment dask gives
    its workers (``pre-spawn-environ``: one BLAS/OpenMP thread, one malloc arena) and SIGINT
    blocked (see :func:`_local_cluster`); nothing to do when it runs already."""
    if scheduler or workers == 0:
        return
    from multiprocessing import forkserver

    import dask

    if "distributed" not in sys.modules:
        _register_distributed_config()
    spawn_env = {**dask.config.get("distributed.nanny.pre-spawn-environ"), "MALLOC_ARENA_MAX": 1}
    env = {k: os.environ.get(k, str(v)) for k, v in spawn_env.items() if v is not None}
    env.setdefault("PYTHONHASHSEED", "6640")  # as dask's nanny sets it for its workers
    # the preload _worker_processes sets too, set here without importing distributed (0.6 s):
    # the server starts importing at once, and this process imports distributed meanwhile
    multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_PRELOAD))
    saved = {k: os.environ.get(k) for k in env}
    _start_resource_tracker()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        os.environ.update(env)
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


#: Set by the CLI from ``hoi --debug``: dask's and the workers' own logs are shown instead of
#: silenced. A module setting rather than a parameter of every pipeline (read when a client starts).
DEBUG = False

#: Loggers that print on stderr while a cluster runs (connection chatter, worker restarts,
#: "Task was destroyed" at shutdown); silenced unless DEBUG.
_NOISY_LOGGERS = ("distributed", "tornado", "asyncio")


def set_debug(flag: bool) -> None:
    """``hoi --debug``: show dask's logs and warnings (a deterministic task error is still not retried)."""
    global DEBUG
    DEBUG = bool(flag)


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence dask's loggers and warnings in this process for the duration (unless DEBUG)."""
    if DEBUG:
        yield
        return
    saved = {name: logging.getLogger(name).level for name in _NOISY_LOGGERS}
    for name in _NOISY_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", module=r"(distributed|tornado)(\.|$)")
            yield
    except BaseException:
        # after an error or a Ctrl-C the cluster's threads may still log while they wind
        # down (after the one-line error): dask stays quiet in this process
        warnings.filterwarnings("ignore", module=r"(distributed|tornado)(\.|$)")
        raise
    for name, level in saved.items():
        logging.getLogger(name).setLevel(level)


class _CtrlC:
    """Ctrl-C while a cluster runs: one KeyboardInterrupt, in the main thread, at once.

    Python runs its SIGINT handler in the main thread, when that thread next runs Python
    code; the kernel may hand the signal to any thread of the process, and then a main
    thread blocked in one of distributed's waits (10 s each) sleeps on. A raise inside a
    garbage-collector callback or a ``__del__`` is printed ("Exception ignored") and lost.
    So, while installed: the signal also wakes a small thread (through
    :func:`signal.set_wakeup_fd`) that re-sends it to the main thread; the handler raises
    once (a second Ctrl-C during the seconds of cleanup is ignored); and :meth:`check`,
    called between tasks and when the cluster closes, raises it if it got lost. Installed
    only in the main thread, over Python's default handler and an unused wakeup fd.
    """

    def __init__(self) -> None:
        self.raised = self.delivered = False
        self._installed = False

    def install(self) -> "_CtrlC":
        import threading

        if threading.current_thread() is not threading.main_thread() or \
                signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)
        try:
            old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except (ValueError, OSError):
            os.close(r), os.close(w)
            return self
        if old_fd != -1:  # someone else's (an asyncio loop in this thread): leave it alone
            signal.set_wakeup_fd(old_fd)
            os.close(r), os.close(w)
            return self
        self._r, self._w, self._main = r, w, threading.main_thread().ident
        self._prev = signal.signal(signal.SIGINT, self._handler)
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self._thread = threading.Thread(target=self._forward, name="hoi-ctrl-c", daemon=True)
            self._thread.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        self._installed = True
        return self

    def _handler(self, signum, frame):
        if self.raised:
            return
        self.raised = True
        raise KeyboardInterrupt

    def _forward(self) -> None:
        while True:
            try:
                data = os.read(self._r, 64)
            except OSError:
                return
            if not data:
                return
            if signal.SIGINT in data and not self.raised:
                try:
                    signal.pthread_kill(self._main, signal.SIGINT)
                except (OSError, ProcessLookupError):
                    return

    def check(self) -> None:
        """Raise the Ctrl-C that was handled but never reached the caller (swallowed)."""
        if self.raised and not self.delivered:
            self.delivered = True
            raise KeyboardInterrupt

    def uninstall(self, exc: BaseException | None = None) -> None:
        if isinstance(exc, KeyboardInterrupt):
            self.delivered = True
        if not self._installed:
            return
        self._installed = False
        signal.signal(signal.SIGINT, self._prev)
        signal.set_wakeup_fd(-1)
        os.close(self._w)  # the forwarding thread reads EOF and ends
        self._thread.join(timeout=1)
        os.close(self._r)


#: The Ctrl-C guard of the cluster now running in this process (None when none runs).
_ctrl_c: _CtrlC | None = None


@contextmanager
def _guard_ctrl_c() -> Iterator[_CtrlC]:
    global _ctrl_c
    guard = _CtrlC().install()
    _ctrl_c = guard
    try:
        yield guard
    except BaseException as exc:
        guard.uninstall(exc)
        raise
    finally:
        _ctrl_c = None
    guard.uninstall()
    guard.check()


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker now, before SIGINT is blocked to start processes.

    The first worker start would start it, and it unblocks SIGINT in the thread that starts
    it (it blocks, spawns, then unblocks rather than restoring). It prints "leaked semaphore
    objects" warnings on our stderr when this process ends without closing the cluster (a
    Ctrl-C during its start); it removes them all the same, so those stay quiet unless DEBUG.
    """
    saved = os.environ.get("PYTHONWARNINGS")
    if not DEBUG:
        os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [saved, "ignore:resource_tracker:UserWarning"]))
    try:
        resource_tracker.ensure_running()
    finally:
        if saved is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved


def _local_cluster(n: int) -> Any:
    """A LocalCluster of ``n`` single-threaded worker processes whose SIGINT is blocked.

    Ctrl-C in a terminal signals the whole process group: workers that took it would each
    print a KeyboardInterrupt traceback. The cluster's event-loop thread is started with
    SIGINT blocked (a thread inherits its creator's signal mask), so the forkserver it
    starts (:func:`_worker_processes`; or :func:`prestart_workers` did, with SIGINT blocked
    too) inherits the blocked mask across fork and exec, and so does every worker forked
    from it, first ones and restarts after a worker death alike: they never see the signal;
    this process gets it, closes the cluster and says how to resume. Only the scheduler
    starts while this thread blocks SIGINT (a fraction of a second); the workers are added
    after, so a Ctrl-C while they start is acted on at once.

    Everything listens on 127.0.0.1 only, on ports the system picks: no dashboard (it
    needs bokeh; the scheduler's plain HTTP routes would otherwise take :8787, with a
    UserWarning when that is in use).
    """
    from distributed import LocalCluster
    from distributed.worker_memory import parse_memory_limit

    quiet = logging.CRITICAL + 1
    _start_resource_tracker()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        cluster = LocalCluster(n_workers=0, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, worker_dashboard_address=None,
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                               memory_limit=parse_memory_limit("auto", 1, n, logger=logging.getLogger(__name__)),
                               silence_logs=logging.WARNING if DEBUG else quiet)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        raise
    try:
        # the scheduler (in this process) hooks a logging callback into the garbage collector:
        # a Ctrl-C landing in it is printed and lost (and its log lines are silenced anyway)
        from distributed.gc import disable_gc_diagnosis

        disable_gc_diagnosis(force=True)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # a Ctrl-C pressed meanwhile is raised here
        cluster.scale(n)
    except BaseException:
        _close(cluster, kill=True)
        raise
    return cluster


def _kill_workers(cluster: Any) -> None:
    """SIGKILL the worker processes of a LocalCluster (their nannies told not to restart them).

    After an error or a Ctrl-C nothing a worker holds is needed (this process writes the
    store), and a worker busy in a task would not stop for seconds; a worker process that
    was still starting when this process exits prints a traceback of its own."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        try:
            nanny.close_gracefully(reason="hoi: interrupted or failed")
        except Exception:
            pass
    for proc in multiprocessing.active_children():
        if proc.name == "Dask Worker process (from Nanny)":
            try:
                proc.kill()
            except Exception:
                pass


def _close(*parts: Any, kill: bool = False) -> None:
    """Close clients and clusters, in order; ``kill``: after an exception, SIGKILL the local
    workers first (:func:`_kill_workers`). After a Ctrl-C during a client's or cluster's start,
    distributed's close can fail on a future the interruption cancelled; the processes are gone
    by then, so that is not worth a second error."""
    for part in parts:
        if part is None:
            continue
        try:
            if kill and hasattr(part, "scale"):
                _kill_workers(part)
            part.close()
        except Exception:
            if DEBUG:
                traceback.print_exc()


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A distributed Client: on ``scheduler`` when given, else a LocalCluster of ``workers``
    single-threaded processes (see :func:`_local_cluster`). Yields None for ``workers == 0``
    (run in this process, no dask). dask's own logs and warnings stay off stderr unless
    :data:`DEBUG`."""
    if scheduler:
        from distributed import Client

        with _quiet(), _guard_ctrl_c():
            client = Client(scheduler, timeout="30s")
            try:
                yield client
            finally:
                _close(client)
        return
    if workers == 0:
        yield None
        return
    from distributed import Client

    n = default_workers() if workers is None else int(workers)
    with _quiet(), _guard_ctrl_c(), _worker_processes():
        cluster = _local_cluster(n)
        client = None
        try:
            client = Client(cluster)
            client.wait_for_workers(n, timeout=300)
            yield client
        except BaseException:
            _close(client, cluster, kill=True)
            raise
        _close(client, cluster)


class _Failed:
    """An exception a task raised, returned as its value.

    A task that raises is logged by the worker ("Compute Failed" with the traceback, on
    the terminal of every worker) and rerun if it has retries; a bad input fails the same
    way every time. Returned as a value, the exception reaches the client once, quietly,
    and is raised there; the worker's traceback travels with it (a note, shown by --debug).
    A worker that dies mid-task is still rescheduled by dask
    (``distributed.scheduler.allowed-failures``).
    """

    __slots__ = ("exc", "trace")

    def __init__(self, exc: BaseException, trace: str):
        self.exc, self.trace = exc, trace


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it pickles, else a RuntimeError with its type and message (same one line)."""
    try:
        pickle.dumps(exc)
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    """Run one task on a worker; an exception comes back as a :class:`_Failed` value."""
    try:
        return fn(item)
    except Exception as exc:
        return _Failed(_portable(exc), "".join(traceback.format_exception(exc)))


def _unwrap(result: Any) -> Any:
    if isinstance(result, _Failed):
        exc = result.exc
        if exc.__traceback__ is None:  # distributed pickles tracebacks where it can (tblib)
            exc.add_note(f"raised on a dask worker:\n{result.trace.rstrip()}")
        raise exc
    return result


def run_in_order(client: Any, fn: Callable[..., Any], items: Sequence[Any], *,
                 window: int | None = None, key_prefix: str = "hoi",
                 on_error: Callable[[int, BaseException], bool] | None = None) -> Iterable[tuple[int, Any]]:
    """Yield ``(i, fn(items[i]))`` in order, computing on ``client`` (or here when None).

    ``on_error(i, exc)`` may return True to skip item i (then ``(i, exc)`` is yielded);
    otherwise the exception propagates. On dask, an exception ``fn`` raises is neither
    logged by the worker nor retried (see :class:`_Failed`); a task whose worker died
    is rerun by the scheduler.
    """
    if client is None:
        for i, item in enumerate(items):
            try:
                yield i, fn(item)
            except Exception as exc:
                if on_error and on_error(i, exc):
                    yield i, exc
                else:
                    raise
        return
    nworkers = max(1, len(client.scheduler_info().get("workers", {})) or 1)
    window = window or 2 * nworkers
    futures: dict[int, Any] = {}
    nxt = 0
    try:
        for i in range(len(items)):
            while nxt < len(items) and nxt < i + window:
                futures[nxt] = client.submit(_call, fn, items[nxt], key=f"{key_prefix}-{nxt}", pure=False)
                nxt += 1
            fut = futures.pop(i)
            try:
                if _ctrl_c is not None:
                    _ctrl_c.check()
                result = _unwrap(fut.result())
            except Exception as exc:
                if on_error and on_error(i, exc):
                    yield i, exc
                    continue
                raise
            finally:
                fut.release()
            yield i, result
    finally:
        for fut in futures.values():
            try:
                fut.cancel()
            except Exception:  # the generator was closed after its cluster (a Ctrl-C): nothing left to cancel
                pass
