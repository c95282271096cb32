"""A pool of worker processes that is always torn down, with the one-process case in-line."""

from __future__ import annotations

import contextlib
import multiprocessing as mp


@contextlib.contextmanager
def worker_pool(workers: int, initializer, initargs: tuple, method: str = "spawn"):
    """Yields a Pool, or None when one worker is asked for (the caller then works in-process)."""
    if workers == 1:
        yield None
        return
    pool = mp.get_context(method).Pool(workers, initializer, initargs)
    try:
        yield pool
    finally:
        pool.terminate()
        pool.join()
