"""BLAS threads for the narrow normal-equation products (issue 14).

A^T A of a tall, narrow A (J <= `NARROW_COLUMNS` columns) is memory-bound: one BLAS thread
streams it as fast as two, and OpenBLAS's threads on a busy machine made it 10-35x slower
(205,892 x 49: 1.5-5.3 s on 2 threads, 0.14 s on one, load ~6; docs/benchmarks.md).
"""

from __future__ import annotations

from contextlib import nullcontext

from threadpoolctl import threadpool_limits

NARROW_COLUMNS = 256


def narrow_product_threads(n_columns: int):
    """Context: BLAS on one thread for a product with at most `NARROW_COLUMNS` columns."""
    if n_columns <= NARROW_COLUMNS:
        return threadpool_limits(limits=1, user_api="blas")
    return nullcontext()


__all__ = ["NARROW_COLUMNS", "narrow_product_threads"]
