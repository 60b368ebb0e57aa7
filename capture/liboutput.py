"""What C libraries (OpenEXR, LibRaw) print on file descriptors 1 and 2 while they read a file.

OpenEXR prints a line per damaged chunk (dozens for one truncated file) straight to fd 2, and a
warning to fd 1, before Python sees its exception: rig's own one-line error would come after
that noise. :func:`library_output` points fds 1 and 2 at temporary files around such a call;
what the library said is logged at debug level (``-vv``) on failure, and passed on unchanged if
the call succeeds.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import threading
from collections.abc import Iterator

log = logging.getLogger(__name__)
_LOCK = threading.RLock()  # the file descriptors are the process's


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(ValueError, OSError, AttributeError):
            stream.flush()


@contextlib.contextmanager
def library_output(what: str) -> Iterator[None]:
    """Capture fds 1 and 2 while the body runs (``what``: the file being read, for the log)."""
    with _LOCK, tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        _flush()
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        failed = False
        try:
            yield
        except BaseException:
            failed = True
            raise
        finally:
            _flush()
            for fd, sink in ((1, out), (2, err)):
                os.dup2(saved[fd], fd)
                os.close(saved[fd])
                sink.seek(0)
                text = sink.read()
                if text and failed:
                    log.debug("%s: the library said:\n%s", what, text.decode("utf-8", "replace"))
                elif text:
                    os.write(fd, text)


__all__ = ["library_output"]
