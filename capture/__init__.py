"""Capture: plans, the session store, raw decoding, HDR merging, colour and EXR I/O."""

from capture.exr import read_exr, write_exr

__all__ = ["read_exr", "write_exr"]
