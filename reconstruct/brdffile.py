"""The BRDF file: one versioned ``.npz`` holding a `FittedBRDF` (read with allow_pickle=False).

Keys (format version 2):

``format``        "rig-brdf" (str)
``version``       2 (int64)
``basis``         basis name (str), ``basis_params`` its parameters (JSON str)
``coefficients``  (C, J) float64, C = 3 (RGB) or 1; rho = basis @ coefficients in 1/sr
``colour_space``  the coefficients' linear RGB space (str: "ACEScg" or "linear-sRGB")
``units``         "1/sr" (str)
``settings``      fit settings (JSON str), ``diagnostics`` per-channel results (JSON str)

Version 1 files (before the colour contract) did not say which space their coefficients are in:
they are refused with a message to refit.

`save_brdf` writes to a temporary name in the same folder and renames (atomic); `load_brdf`
raises `FormatError` naming the file for a wrong format, version or a missing key. `export_merl`
tabulates the BRDF at the MERL bin centres (`reconstruct.merl.tabulate_merl`) and writes
``.binary`` in linear sRGB (MERL's convention), converting from the BRDF's own space.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from reconstruct.atomic import write_atomically
from reconstruct.bases import make_basis
from reconstruct.colourspace import BRDF_UNITS
from reconstruct.fit import FittedBRDF
from reconstruct.merl import tabulate_merl, write_merl
from rig.errors import FormatError, InputError, RigError

FORMAT = "rig-brdf"
VERSION = 2
KEYS = (
    "format",
    "version",
    "basis",
    "basis_params",
    "coefficients",
    "colour_space",
    "units",
    "settings",
    "diagnostics",
)


def _json(value) -> str:
    return json.dumps(value, sort_keys=True, allow_nan=True, default=_default)


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")


def save_brdf(path: str | Path, brdf: FittedBRDF) -> Path:
    """Write ``brdf`` to ``path`` (.npz) atomically; returns the path."""
    path = Path(path)
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION, dtype=np.int64),
        "basis": np.array(brdf.basis.name),
        "basis_params": np.array(_json(brdf.basis.params)),
        "coefficients": np.asarray(brdf.coefficients, dtype=np.float64),
        "colour_space": np.array(brdf.colour_space),
        "units": np.array(BRDF_UNITS),
        "settings": np.array(_json(brdf.settings)),
        "diagnostics": np.array(_json(brdf.diagnostics)),
    }
    return write_atomically(path, lambda f: np.savez(f, **arrays))


def load_brdf(path: str | Path) -> FittedBRDF:
    """Read a BRDF file written by `save_brdf` (FormatError / InputError on a bad file)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such BRDF file")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != b"PK\x03\x04":  # an .npz is a zip archive; numpy would talk of pickles
        raise FormatError(
            f"{path}: not a rig BRDF file (an .npz archive starts with 'PK\\x03\\x04', this "
            f"file with {magic!r}); write one with `rig reconstruct --out FILE.npz`"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" in z.files and str(z["format"]) != FORMAT:
                raise FormatError(f"{path}: format {str(z['format'])!r} is not {FORMAT!r}")
            version = int(z["version"]) if "version" in z.files else VERSION
            if version == 1:
                raise FormatError(
                    f"{path}: BRDF file version 1 does not record its colour space; refit it "
                    f"with this rig (which writes version {VERSION})"
                )
            if version != VERSION:
                raise FormatError(
                    f"{path}: BRDF file version {version} is not supported; this rig reads "
                    f"version {VERSION}"
                )
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise FormatError(f"{path}: BRDF file is missing key(s) {', '.join(missing)}")
            name = str(z["basis"])
            params = json.loads(str(z["basis_params"]))
            coefficients = np.array(z["coefficients"], dtype=np.float64)
            space = str(z["colour_space"])
            if str(z["units"]) != BRDF_UNITS:
                raise FormatError(
                    f"{path}: BRDF units {str(z['units'])!r}; expected {BRDF_UNITS!r}"
                )
            settings = json.loads(str(z["settings"]))
            diagnostics = json.loads(str(z["diagnostics"]))
    except RigError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not a readable rig BRDF file ({exc})") from exc
    try:
        basis = make_basis(name, **params)
        return FittedBRDF(basis, coefficients, settings, diagnostics, colour_space=space)
    except RigError as exc:
        raise FormatError(f"{path}: {exc}") from exc


def export_merl(brdf, path: str | Path) -> Path:
    """Tabulate any BRDF (a `FittedBRDF` or a model) and write it as MERL ``.binary``, whose
    convention is linear sRGB: a BRDF in another space is converted first (a model without a
    ``colour_space`` is taken to be linear sRGB already)."""
    path = Path(path)
    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    write_merl(path, tabulate_merl(brdf))
    return path


__all__ = ["FORMAT", "VERSION", "export_merl", "load_brdf", "save_brdf"]
