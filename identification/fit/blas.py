"""How many threads the BLAS and LAPACK (numpy's and scipy's) run on while a fit's linear algebra runs.

A fit's matrices are small (hundreds to a few thousand rows, tens of columns): there a
multithreaded BLAS only adds overhead, large on a busy machine, and numpy's and scipy's
libraries, each with its own threads, slow each other down when their calls alternate. So the
fit runs on one thread unless told otherwise.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

__all__ = ["blas_threads"]

#: The limits set by the :func:`blas_threads` blocks now running, innermost last.
_active: list[int] = []


@functools.cache
def _threadpools():
    # inspecting the loaded BLAS libraries takes a while: once, after numpy's and scipy's are loaded
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def blas_threads(threads: int | None) -> Iterator[None]:
    """Run the block with the BLAS and LAPACK (numpy's and scipy's) on ``threads`` threads.

    A block inside one that set the same limit changes nothing (and costs nothing).

    Args:
        threads: Threads, at least 1; None leaves the BLAS as the caller set it.
    """
    if threads is None or (_active and _active[-1] == threads):
        yield
        return
    with _threadpools().limit(limits=threads, user_api="blas"):
        _active.append(threads)
        try:
            yield
        finally:
            _active.pop()
