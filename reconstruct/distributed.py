"""The streamed normal equations on Dask (issue 6): batches of frames as tasks, tree-summed.

`accumulate_dask` runs exactly the computation of `reconstruct.multiframe.accumulate`: the same
batches of ``batch_size`` frames, each summed in frame order by `batch_normal_equations`, and the
batch partials added along the same fixed binary tree (`tree_split`). Floating-point addition is
commutative, so which worker runs a task, and when, cannot change the result: a Dask run equals
the single-process run (to rounding of the BLAS products, in practice bit for bit).

Frames travel to the workers in one of two ways:

* a list of in-memory `Frame` objects is scattered to the workers, one batch per future;
* a `FrameSource` (a session, a video: cheap to pickle) is sent once, and each task loads its own
  frames with ``source.load(i)`` on the worker, so the client never holds the pixels.

`dask_client` opens a `distributed.LocalCluster` (processes, one thread each) by default, or
connects to a running scheduler. Network exposure: the local cluster's scheduler, workers and
nannies listen on 127.0.0.1 only and its dashboard is off unless asked for (``dashboard=
"HOST:PORT"``). Anyone who can reach a Dask scheduler can run code on it, so a remote scheduler
should be ``tls://host:port`` with the Dask security configuration (``distributed.comm.tls``:
``ca-file``, ``client.cert``, ``client.key``; docs/real-bench.md); plain ``tcp://`` to a host
that is not this machine is logged as a warning. Dask is imported only here and only when called,
so the numerical core does not depend on it.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from reconstruct.multiframe.frames import Frame, Frames, FrameSource, Progress
from reconstruct.multiframe.normal_equations import (
    DEFAULT_BATCH_FRAMES,
    DEFAULT_CHUNK_PIXELS,
    FoldedNormalEquations,
    NormalEquations,
    batch_normal_equations,
    batches,
    fold_rule,
    tree_split,
)
from rig.errors import ConfigError, InputError

log = logging.getLogger(__name__)


class _Slice:
    """Frames of one batch that travel with their global indices (the fold rule needs them)."""

    def __init__(self, frames: Sequence[Frame], start: int):
        self.frames, self.start = list(frames), start

    def __len__(self) -> int:
        return self.start + len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i - self.start]


def _batch_of_frames(
    frames: Sequence[Frame], start: int, basis: Any, kw: dict
) -> FoldedNormalEquations:
    view = _Slice(frames, start)
    return batch_normal_equations(view, range(start, len(view)), basis, **kw)


def _batch_of_source(
    source: FrameSource, indices: list[int], basis: Any, kw: dict
) -> FoldedNormalEquations:
    return batch_normal_equations(source, indices, basis, **kw)


def accumulate_dask_folds(
    frames: Frames,
    basis: Any,
    *,
    client: Any,
    n_folds: int = 1,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    batch_size: int = DEFAULT_BATCH_FRAMES,
    progress: Progress | None = None,
    assemble: Callable | None = None,
) -> FoldedNormalEquations:
    """Streamed normal equations of all frames, split into folds, computed as Dask tasks on
    ``client`` (a `distributed.Client`). Same batches, folds and summation tree as
    `multiframe.accumulate_folds`, so the same result."""
    from distributed import as_completed

    n = len(frames)
    if n == 0:
        raise InputError("multi-frame fit: no frames")
    plan = batches(n, batch_size)
    kw = {
        "dtype": np.dtype(dtype),
        "chunk_pixels": chunk_pixels,
        "n_folds": int(n_folds),
        "fold_by": fold_rule(n, n_folds),
        "assemble": assemble,
    }
    basis_f = client.scatter(basis, broadcast=True, hash=False)
    lazy = isinstance(frames, FrameSource) and not isinstance(frames, Sequence)
    if lazy:
        source_f = client.scatter(frames, broadcast=True, hash=False)
        parts = [
            client.submit(_batch_of_source, source_f, list(idx), basis_f, kw, pure=False)
            for idx in plan
        ]
    else:
        parts = []
        for idx in plan:
            batch_f = client.scatter([frames[i] for i in idx], hash=False)
            parts.append(
                client.submit(_batch_of_frames, batch_f, idx.start, basis_f, kw, pure=False)
            )
    sizes = {p.key: len(idx) for p, idx in zip(parts, plan, strict=True)}
    total = _tree(client, parts)
    done = 0
    for fut in as_completed(parts, loop=client.loop):
        if fut.status == "error":
            fut.result()  # re-raises the worker's exception here
        done += sizes[fut.key]
        if progress is not None:
            progress(done, n)
    result = total.result()
    log.debug("dask accumulation: %d frames in %d batches", n, len(plan))
    return result


def accumulate_dask(frames: Frames, basis: Any, *, client: Any, **kw) -> NormalEquations:
    """`accumulate_dask_folds` with one fold: the normal equations of all frames."""
    return accumulate_dask_folds(frames, basis, client=client, **kw).folds[0]


def _tree(client: Any, parts: list[Any]) -> Any:
    """Sum futures along the fixed tree of `multiframe.tree_split`."""
    if len(parts) == 1:
        return parts[0]
    m = tree_split(len(parts))
    return client.submit(
        operator.add, _tree(client, parts[:m]), _tree(client, parts[m:]), pure=False
    )


def _is_loopback(host: str | None) -> bool:
    import ipaddress

    if host in (None, "", "localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def scheduler_security(scheduler: str):
    """The `distributed.security.Security` to reach ``scheduler`` with: for ``tls://`` the Dask
    configuration's (``distributed.comm.tls.ca-file``, ``client.cert``, ``client.key``; a
    ConfigError if it names no CA), else None (``tcp://`` to another host is logged as a warning:
    the connection is neither encrypted nor authenticated)."""
    from urllib.parse import urlsplit

    from distributed.security import Security

    scheme, _, rest = scheduler.partition("://")
    if not rest or scheme not in ("tcp", "tls"):
        raise ConfigError(
            f"dask scheduler {scheduler!r} is not an address; expected tls://host:port "
            "(or tcp://host:port on this machine)"
        )
    if scheme == "tls":
        security = Security()  # from the Dask configuration
        if not security.tls_ca_file:
            raise ConfigError(
                f"dask scheduler {scheduler}: tls:// needs the Dask security configuration "
                "(distributed.comm.tls.ca-file, client.cert and client.key, e.g. in "
                "~/.config/dask/distributed.yaml; see docs/real-bench.md)"
            )
        return security
    host = urlsplit(scheduler).hostname
    if not _is_loopback(host):
        log.warning(
            "dask scheduler %s: plain tcp:// to another host is neither encrypted nor "
            "authenticated, and whoever reaches the scheduler can run code on it; use tls:// "
            "with the Dask security configuration (docs/real-bench.md)",
            scheduler,
        )
    return None


@contextmanager
def dask_client(
    scheduler: str | None = None,
    *,
    n_workers: int | None = None,
    threads_per_worker: int = 1,
    processes: bool = True,
    dashboard: str | None = None,
    profile: bool = False,
    loop_threads: int | None = None,
) -> Iterator[Any]:
    """A `distributed.Client`: connected to ``scheduler`` (``tls://host:port`` or
    ``tcp://host:port``) if given, else to a new `LocalCluster` of ``n_workers`` (default: one per
    core) with ``threads_per_worker`` threads each, in separate processes unless
    ``processes=False``, listening on 127.0.0.1 only, with its dashboard at ``dashboard``
    ("HOST:PORT"; default: no dashboard). Everything opened here is closed on exit.

    Local workers run the compiled loops on ``loop_threads`` threads each (default
    ``threads_per_worker``: ``RIG_NUM_THREADS`` in their environment; left to themselves each
    worker would start one per core, n_workers x cores threads on the cores) and without
    Dask's statistical profiler unless ``profile`` (it samples every task thread's stack every
    10 ms under the GIL; docs/benchmarks.md, issue 14, measures both)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        security = scheduler_security(scheduler)
        try:
            client = Client(scheduler, timeout=10, set_as_default=False, security=security)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"dask scheduler {scheduler}: cannot connect ({exc})") from exc
        try:
            yield client
        finally:
            client.close()
        return
    if n_workers is not None and n_workers < 1:
        raise ConfigError(f"dask workers {n_workers} must be >= 1")
    env = {"RIG_NUM_THREADS": str(loop_threads or threads_per_worker)}
    with (
        dask.config.set({"distributed.worker.profile.enabled": bool(profile)}),
        LocalCluster(
            n_workers=n_workers,
            threads_per_worker=threads_per_worker,
            processes=processes,
            # every server (scheduler, workers, their HTTP routes) on 127.0.0.1: with inproc://
            # or no dashboard address, Dask's HTTP servers would listen on every interface
            host="127.0.0.1",
            protocol="tcp://",
            dashboard_address=dashboard or "127.0.0.1:0",
            scheduler_kwargs={"dashboard": dashboard is not None},
            silence_logs=logging.WARNING,
            # worker processes only: threads in this process share its RIG_NUM_THREADS
            **({"env": env} if processes else {}),
        ) as cluster,
        Client(cluster, set_as_default=False) as client,
    ):
        yield client


__all__ = [
    "accumulate_dask",
    "accumulate_dask_folds",
    "dask_client",
    "scheduler_security",
]
