"""A report page as one PNG contact sheet (``rig report --format png``)."""

from __future__ import annotations

import cv2
import numpy as np


def contact_sheet(page, width: int = 1600) -> np.ndarray:
    """All the page's figures tiled into one uint8 RGB image, in page order."""
    tiles = []
    for s in page.sections:
        for f in s.figures:
            img = cv2.imdecode(np.frombuffer(f.png, np.uint8), cv2.IMREAD_COLOR)
            if img is not None:
                tiles.append(img)
    col_w = width // 3
    rows, row = [], []
    for t in tiles:
        t = cv2.resize(
            t, (col_w, max(1, round(t.shape[0] * col_w / t.shape[1]))), interpolation=cv2.INTER_AREA
        )
        row.append(t)
        if len(row) == 3:
            rows.append(row)
            row = []
    if row:
        rows.append(row)
    lines = []
    for r in rows:
        h = max(t.shape[0] for t in r)
        canvas = np.full((h, width, 3), 255, np.uint8)
        for k, t in enumerate(r):
            canvas[: t.shape[0], k * col_w : k * col_w + t.shape[1]] = t
        lines.append(canvas)
    sheet = np.concatenate(lines, axis=0) if lines else np.full((10, width, 3), 255, np.uint8)
    return sheet[..., ::-1]  # BGR -> RGB


__all__ = ["contact_sheet"]
