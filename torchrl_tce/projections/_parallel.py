"""Split batched LAPACK calls across threads on CPU.

PyTorch runs batched ``eigvalsh`` / ``solve_triangular`` on CPU one matrix after another on a
single thread (the per-matrix LAPACK calls are too small to be threaded internally). Calling the
same function on row chunks from a small thread pool (the calls release the GIL) uses all of
``torch.get_num_threads()`` cores. The pool is created lazily per process, so forked workers
(e.g. data collectors) get their own.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import Tensor

__all__ = ["batch_parallel"]

_LOCK = threading.Lock()
_POOL: ThreadPoolExecutor | None = None
_POOL_KEY: tuple[int, int] | None = None

#: Fewer rows than this run in the calling thread.
MIN_ROWS = 32
#: Off by default: in isolation on an idle 2-core machine splitting cut a 256 x 63 x 63
#: ``eigvalsh`` from ~25 ms to ~15 ms, but end to end on a busy machine it was ~10% slower.
ENABLED = False


def _pool(workers: int) -> ThreadPoolExecutor:
    global _POOL, _POOL_KEY
    key = (os.getpid(), workers)
    with _LOCK:
        if _POOL is None or _POOL_KEY != key:
            _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="tce-proj")
            _POOL_KEY = key
        return _POOL


def _call_no_grad(fn: Callable[..., Tensor], *args: Tensor) -> Tensor:
    with torch.no_grad():
        return fn(*args)


def batch_parallel(fn: Callable[..., Tensor], *tensors: Tensor) -> Tensor:
    """``fn(*tensors)`` evaluated on row chunks (leading dim) in parallel, without autograd.

    Falls back to a plain call unless ``ENABLED``, and on non-CPU devices, with a single thread,
    for small batches or when autograd would need to record ``fn``. ``fn`` must act row-wise and return one tensor
    whose leading dimension matches the inputs'.

    Example:
        >>> A = torch.eye(3).expand(64, 3, 3) * 2.0  # runs serially unless ENABLED
        >>> batch_parallel(torch.linalg.eigvalsh, A).shape
        torch.Size([64, 3])
    """
    rows = tensors[0].shape[0]
    workers = min(torch.get_num_threads(), max(1, rows // (MIN_ROWS // 2)))
    needs_graph = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    if (
        not ENABLED
        or workers < 2
        or rows < MIN_ROWS
        or tensors[0].device.type != "cpu"
        or needs_graph
    ):
        return fn(*tensors)
    bounds = [rows * i // workers for i in range(workers + 1)]
    pool = _pool(workers)
    futures = [
        pool.submit(_call_no_grad, fn, *(t[lo:hi] for t in tensors))
        for lo, hi in zip(bounds[:-1], bounds[1:])
    ]
    return torch.cat([f.result() for f in futures])
