"""Progress of long steps on stderr: a bar on a terminal, plain lines in a log, or nothing.

Every long command takes ``--progress auto|bar|plain|none`` (:func:`add_progress_option`;
``--no-progress`` is ``--progress none``). ``auto`` is ``bar`` when stderr is a terminal, else
``plain``: one line per step (or per tenth of the total), no carriage returns or cursor codes;
a transient bar (``leave=False``, e.g. each stage of ``rig calibrate``) one line when it ends.
"""

from __future__ import annotations

import argparse
import sys

MODES = ("auto", "bar", "plain", "none")


def add_progress_option(p: argparse.ArgumentParser) -> None:
    """``--progress MODE`` and its alias ``--no-progress`` (dest ``progress``)."""
    p.add_argument(
        "--progress",
        choices=MODES,
        default="auto",
        help="progress on stderr: a bar (on a terminal: auto), plain lines (a log: auto) or none",
    )
    p.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const="none",
        help="no progress output (the same as --progress none)",
    )


def resolve(mode: str | bool | None) -> str:
    """``bar``, ``plain`` or ``none`` for a mode (True: auto, False/None: none)."""
    if mode is True:
        mode = "auto"
    if mode in (False, None):
        return "none"
    if mode not in MODES:
        raise ValueError(f"progress mode {mode!r} is unknown; valid: {', '.join(MODES)}")
    if mode == "auto":
        return "bar" if sys.stderr.isatty() else "plain"
    return mode


class PlainProgress:
    """The parts of tqdm's interface rig uses, printed as whole lines (for logs)."""

    def __init__(self, iterable=None, *, total=None, initial=0, desc="", unit="it", leave=True,
                 **_):  # fmt: skip
        self.iterable, self.desc, self.unit = iterable, desc, unit
        # a transient bar (leave=False: gone from a terminal when done) is one line in a log
        self.leave, self._closed = leave, False
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.n, self._tenth = total, initial, -1
        self._postfix = ""

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)
        self.close()

    def _line(self) -> None:
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        extra = f" ({self._postfix})" if self._postfix else ""
        print(f"{self.desc}: {done} {self.unit}{extra}", file=sys.stderr, flush=True)

    def update(self, n: int = 1) -> None:
        self.n += n
        if not self.leave:
            return
        if not self.total:
            self._line()
            return
        tenth = int(10 * self.n / self.total)
        if tenth != self._tenth:
            self._tenth = tenth
            self._line()

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self._postfix = text

    def set_description(self, desc: str, refresh: bool = True) -> None:
        self.desc = desc

    def refresh(self) -> None:
        pass

    def reset(self, total=None) -> None:
        self.n, self.total, self._tenth = 0, total, -1

    def write(self, text: str, file=None, **_) -> None:
        print(text, file=file or sys.stderr, flush=True)

    def close(self) -> None:
        """A transient bar's one line, when it ends (once)."""
        if not self.leave and not self._closed:
            self._line()
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(iterable=None, *, mode: str | bool | None = "auto", **kw):
    """A tqdm bar on stderr (``bar``), a :class:`PlainProgress` (``plain``) or a disabled tqdm
    (``none``); keyword arguments as tqdm's (total, initial, desc, unit, leave, ...)."""
    kind = resolve(mode)
    if kind == "plain":
        return PlainProgress(iterable, **kw)
    from tqdm import tqdm

    kw.setdefault("file", sys.stderr)
    kw.setdefault("dynamic_ncols", True)
    return tqdm(iterable, disable=kind == "none", **kw)


def end_bars() -> None:
    """Close every bar still drawn, so that what is printed next starts on a line of its own."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


__all__ = ["MODES", "PlainProgress", "add_progress_option", "end_bars", "progress_bar", "resolve"]
