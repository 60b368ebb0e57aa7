"""OpenEXR I/O for images, normal maps and environment maps (float32, linear, lossless ZIP).

The only module that touches the OpenEXR package. Metadata are stored as string attributes
(OpenEXR keeps Python floats as float32, which would lose precision); JSON-encode anything richer.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import OpenEXR

from capture.liboutput import library_output
from rig.errors import InputError

_RESERVED = {
    "channels",
    "compression",
    "dataWindow",
    "displayWindow",
    "lineOrder",
    "pixelAspectRatio",
    "screenWindowCenter",
    "screenWindowWidth",
    "type",
    "name",
    "version",
    "chunkCount",
    "tiles",
}


def write_exr(
    path: str | Path, image: np.ndarray, metadata: Mapping[str, str] | None = None
) -> None:
    """Write an (H, W, 3) or (H, W) array as float32 RGB / Y, ZIP-compressed.

    Writes to a temporary name and renames, so a crash never leaves a half-written file.
    """
    path = Path(path)
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4)):
        raise InputError(
            f"{path}: cannot write an image of shape {arr.shape} as EXR; "
            "expected (H, W), (H, W, 3) or (H, W, 4)"
        )
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    name = "Y" if arr.ndim == 2 else ("RGB" if arr.shape[2] == 3 else "RGBA")
    header: dict[str, object] = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
    }
    for key, value in (metadata or {}).items():
        if key in _RESERVED:
            raise InputError(f"{path}: metadata key {key!r} is reserved by OpenEXR")
        header[key] = str(value)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with OpenEXR.File(header, {name: arr}) as f:
        f.write(str(tmp))
    tmp.replace(path)


def read_exr(path: str | Path, *, with_metadata: bool = False):
    """Read an EXR as float32 (H, W, 3) (or (H, W) for a single channel).

    Returns the array, or ``(array, metadata)`` with the string attributes when ``with_metadata``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such EXR file")
    try:
        with library_output(str(path)), OpenEXR.File(str(path), separate_channels=False) as f:
            header = dict(f.header())
            channels = f.channels()
            if "RGB" in channels:
                arr = channels["RGB"].pixels
            elif "RGBA" in channels:
                arr = channels["RGBA"].pixels[..., :3]
            elif len(channels) == 1:
                arr = next(iter(channels.values())).pixels
            else:
                raise InputError(
                    f"{path}: EXR has channels {sorted(channels)}; expected RGB, RGBA or one channel"
                )
            arr = np.array(arr, dtype=np.float32, copy=True)
    except InputError:
        raise
    except Exception as exc:  # OpenEXR raises bare RuntimeError / ValueError on bad files
        raise InputError(f"{path}: not a readable OpenEXR file ({exc})") from exc
    if not with_metadata:
        return arr
    meta = {k: v for k, v in header.items() if k not in _RESERVED and isinstance(v, str)}
    return arr, meta


__all__ = ["read_exr", "write_exr"]
