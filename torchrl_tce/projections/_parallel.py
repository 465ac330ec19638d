"""Split batched per-matrix work of the projections across CPU cores (opt-in).

PyTorch runs a batched ``eigvalsh`` on CPU one matrix after another on one thread (the
per-matrix LAPACK calls are too small to be threaded internally). Calling it on row chunks from a
small thread pool (the calls release the GIL) uses all of ``torch.get_num_threads()`` cores: on
the 2-core benchmark machine 256 matrices of dimension 63 took 15-19 ms instead of 25-29 ms.
That only helps a *contextual* covariance (one matrix per row); TCE's default shared
covariance projects one matrix. The KL projection therefore uses it only when asked
(``KLProjection(..., cpu_thread_pool=True)``; ``benchmarks/bench_projection.py`` times both).

Each pool thread runs its ops single threaded: it sets its own OpenMP and MKL thread counts to
one (per-thread settings, so the caller's intra-op parallelism is untouched). Without that,
every pool thread would start its own OpenMP team and the spinning teams oversubscribe the
cores. Where the runtime cannot be found (no ``/proc``, another OpenMP runtime) the calls stay
serial. The pool is created lazily per process, so forked workers (e.g. data collectors) get
their own; calls from inside a pool thread run serially.
"""

from __future__ import annotations

import ctypes
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch
from torch import Tensor

__all__ = ["batch_parallel", "parallel_workers", "run_chunks"]

_LOCK = threading.Lock()
_POOL: ThreadPoolExecutor | None = None
_POOL_KEY: tuple[int, int] | None = None
_POOL_SINGLE_THREADED = False
_LOCAL = threading.local()

#: Fewer rows than this run in the calling thread.
MIN_ROWS = 32


def _loaded_libraries(prefixes: tuple[str, ...]) -> list[ctypes.CDLL]:
    """Shared libraries already mapped into this process whose file names start with a prefix."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if ".so" in line}
    except OSError:
        return []
    libraries = []
    for path in sorted(paths):
        if os.path.basename(path).startswith(prefixes):
            try:
                libraries.append(ctypes.CDLL(path))
            except OSError:
                continue
    return libraries


def _single_threaded_worker() -> None:
    _LOCAL.in_pool = True
    torch.get_num_threads()  # PyTorch's per-thread OpenMP set-up, which the calls below override
    # Both settings are per thread: OpenMP's thread count, and MKL's (MKL would otherwise start
    # its own OpenMP team inside BLAS / LAPACK calls). The C entry point of MKL's setting is
    # the capitalised symbol; the lower-case one is the Fortran interface (argument by pointer).
    for library in _loaded_libraries(("libgomp", "libiomp5", "libomp", "libtorch_cpu", "libmkl_rt")):
        for name in ("omp_set_num_threads", "MKL_Set_Num_Threads_Local"):
            setter = getattr(library, name, None)
            if setter is not None:
                setter(ctypes.c_int(1))


def _pool() -> ThreadPoolExecutor:
    global _POOL, _POOL_KEY, _POOL_SINGLE_THREADED
    workers = max(2, torch.get_num_threads())
    key = (os.getpid(), workers)
    with _LOCK:
        if _POOL is None or _POOL_KEY != key:
            if _POOL is not None and _POOL_KEY is not None and _POOL_KEY[0] == key[0]:
                _POOL.shutdown(wait=False)  # the thread count changed
            _POOL = ThreadPoolExecutor(
                max_workers=workers, thread_name_prefix="tce-proj", initializer=_single_threaded_worker
            )
            _POOL_KEY = key
            _POOL_SINGLE_THREADED = _POOL.submit(torch.get_num_threads).result() == 1
        return _POOL


def parallel_workers(rows: int, device: torch.device) -> int:
    """Number of pool threads to use for ``rows`` rows on ``device`` (1: run in the caller)."""
    if (
        rows < MIN_ROWS
        or device.type != "cpu"
        or torch.get_num_threads() < 2
        or getattr(_LOCAL, "in_pool", False)
    ):
        return 1
    _pool()
    if not _POOL_SINGLE_THREADED:
        return 1
    return max(1, min(torch.get_num_threads(), rows // (MIN_ROWS // 2)))


def _call_no_grad(fn: Callable[..., Any], *args: Any) -> Any:
    with torch.no_grad():
        return fn(*args)


def batch_parallel(fn: Callable[..., Tensor], *tensors: Tensor) -> Tensor:
    """``fn(*tensors)`` evaluated on row chunks (leading dim) in parallel, without autograd.

    Falls back to a plain call when :func:`parallel_workers` says 1 or when autograd would need
    to record ``fn``. ``fn`` must act row-wise and return one tensor whose leading dimension
    matches the inputs'.

    Example:
        >>> A = torch.eye(3).expand(64, 3, 3) * 2.0
        >>> batch_parallel(torch.linalg.eigvalsh, A).shape
        torch.Size([64, 3])
    """
    rows = tensors[0].shape[0]
    needs_graph = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    if needs_graph or parallel_workers(rows, tensors[0].device) < 2:
        return fn(*tensors)
    parts: dict[int, Tensor] = {}

    def chunk(lo: int, hi: int) -> None:
        parts[lo] = fn(*(t[lo:hi] for t in tensors))

    run_chunks(chunk, rows, tensors[0].device)
    return torch.cat([parts[lo] for lo in sorted(parts)])


def run_chunks(fn: Callable[[int, int], Any], rows: int, device: torch.device) -> None:
    """``fn(lo, hi)`` on contiguous row chunks covering ``range(rows)``, in parallel where
    :func:`parallel_workers` allows, without autograd; ``fn`` writes into preallocated outputs.

    Example:
        >>> out = torch.zeros(64)
        >>> def fill(lo, hi):
        ...     out[lo:hi] = torch.arange(lo, hi)
        >>> run_chunks(fill, 64, out.device)
        >>> bool(torch.equal(out, torch.arange(64.0)))
        True
    """
    workers = parallel_workers(rows, device)
    if workers < 2:
        _call_no_grad(fn, 0, rows)
        return
    bounds = [rows * i // workers for i in range(workers + 1)]
    pool = _pool()
    futures = [pool.submit(_call_no_grad, fn, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
    for future in futures:
        future.result()
