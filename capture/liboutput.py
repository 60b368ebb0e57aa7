"""What C libraries (OpenEXR, LibRaw) print on file descriptors 1 and 2 while they read a file.

OpenEXR prints a line per damaged chunk (dozens for one truncated file) straight to fd 2, and a
warning to fd 1, before Python sees its exception: rig's own one-line error would come after
that noise. :func:`library_output` points fds 1 and 2 at temporary files around such a call;
what the library said is logged at debug level (``-vv``) on failure, and passed on unchanged if
the call succeeds.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import io
import logging
import os
import sys
import tempfile
import threading
from collections.abc import Iterator

log = logging.getLogger(__name__)
_LOCK = threading.RLock()  # the file descriptors are the process's


def _flush() -> None:
    """Python's buffers and C stdio's (where C++ std::cout lands), so each goes where it was
    meant to, before the descriptors move."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(ValueError, OSError, AttributeError):
            stream.flush()
    _libc().fflush(None)


@functools.cache
def _libc():
    return ctypes.CDLL(None)


@contextlib.contextmanager
def library_output(what: str) -> Iterator[None]:
    """Capture fds 1 and 2 while the body runs (``what``: the file being read, for the log)."""
    # the bindings write some of it through sys.stdout (which need not be fd 1), C and C++
    # code the rest straight to the descriptors: both are caught
    py_out, py_err = io.StringIO(), io.StringIO()
    with _LOCK, tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        _flush()
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        failed = False
        try:
            with contextlib.redirect_stdout(py_out), contextlib.redirect_stderr(py_err):
                yield
        except BaseException:
            failed = True
            raise
        finally:
            _flush()
            for fd, sink, py, stream in (
                (1, out, py_out, sys.stdout),
                (2, err, py_err, sys.stderr),
            ):
                os.dup2(saved[fd], fd)
                os.close(saved[fd])
                sink.seek(0)
                text = sink.read()
                if failed and (text or py.getvalue()):
                    log.debug("%s: the library said:\n%s%s", what, py.getvalue(),
                              text.decode("utf-8", "replace"))  # fmt: skip
                elif text or py.getvalue():
                    os.write(fd, text)
                    stream.write(py.getvalue())


__all__ = ["library_output"]
