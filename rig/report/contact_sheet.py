"""The report as one PNG contact sheet (`rig report --format png`): the verdict banner (the
verdict, the numbers behind it, what to do next), then every figure of the page in page order,
each with its section, title, caption and numbers written under it."""

from __future__ import annotations

import textwrap

import cv2
import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

from rig.report.html import STATUS_WORDS, Page

#: text colours per status (RGB)
STATUS_RGB = {"ok": (42, 138, 62), "warn": (178, 107, 0), "bad": (204, 34, 17),
              "missing": (170, 51, 51)}  # fmt: skip
#: figures per row of the sheet
COLUMNS = 3


def _font(size: int, bold: bool = False):
    props = font_manager.FontProperties(family="DejaVu Sans", weight="bold" if bold else "normal")
    return ImageFont.truetype(font_manager.findfont(props), size)


def _text_block(lines: list[tuple[str, tuple[int, int, int], bool, int]], width: int) -> np.ndarray:
    """White RGB block of ``width`` px holding each (text, colour, bold, size) line, wrapped."""
    wrapped = []
    for text, colour, bold, size in lines:
        font = _font(size, bold)
        chars = max(10, int(width / (0.55 * size)))
        for part in textwrap.wrap(text, chars) or [""]:
            wrapped.append((part, colour, font, size))
    height = sum(int(size * 1.35) for *_, size in wrapped) + 8
    img = Image.new("RGB", (width, max(height, 1)), "white")
    draw = ImageDraw.Draw(img)
    y = 4
    for text, colour, font, size in wrapped:
        draw.text((6, y), text, fill=colour, font=font)
        y += int(size * 1.35)
    return np.asarray(img)


def _banner(page: Page, width: int) -> np.ndarray | None:
    s = page.summary
    if s is None:
        return None
    grey = (70, 80, 90)
    lines = [(page.title, (29, 35, 42), True, 22),
             (f"Verdict: {STATUS_WORDS[s.status].upper()}: {s.headline}", STATUS_RGB[s.status],
              True, 20)]  # fmt: skip
    for m in s.measures:
        lines.append((f"{m.text}  {STATUS_WORDS[m.status]}  {m.label} ({m.rule})",
                      STATUS_RGB.get(m.status, grey), False, 15))  # fmt: skip
    for k, a in enumerate(s.actions, 1):
        lines.append((f"Next {k}. {a}", grey, False, 15))
    parts = [_text_block(lines, width)]
    if s.figure is not None:
        img = cv2.imdecode(np.frombuffer(s.figure.png, np.uint8), cv2.IMREAD_COLOR)
        if img is not None:
            img = img[..., ::-1]
            if img.shape[1] > width:
                img = cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1])),
                                 interpolation=cv2.INTER_AREA)  # fmt: skip
            row = np.full((img.shape[0], width, 3), 255, np.uint8)
            row[:, : img.shape[1]] = img
            parts.append(row)
    parts.append(np.full((6, width, 3), 200, np.uint8))
    return np.concatenate(parts, axis=0)


def contact_sheet(page, width: int = 1600) -> np.ndarray:
    """All the page's figures tiled into one uint8 RGB image, in page order, under the verdict
    banner; each tile captioned with its section, title, caption and numbers."""
    col_w = width // COLUMNS
    tiles = []
    for s in page.sections:
        for f in s.figures:
            img = cv2.imdecode(np.frombuffer(f.png, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                continue
            img = img[..., ::-1]
            img = cv2.resize(img, (col_w, max(1, round(img.shape[0] * col_w / img.shape[1]))),
                             interpolation=cv2.INTER_AREA)  # fmt: skip
            status = f" ({STATUS_WORDS[s.status]})" if s.status != "ok" else ""
            lines = [(f"{s.title}{status}: {f.title}", STATUS_RGB.get(s.status, (0, 0, 0))
                      if s.status != "ok" else (29, 35, 42), True, 13)]  # fmt: skip
            if f.caption:
                lines.append((f.caption, (70, 80, 90), False, 12))
            lines += [(f"{k}: {v}", (29, 35, 42), False, 12) for k, v in f.numbers]
            tiles.append(np.concatenate([img, _text_block(lines, col_w)], axis=0))
    rows = [tiles[i : i + COLUMNS] for i in range(0, len(tiles), COLUMNS)]
    lines = []
    banner = _banner(page, width)
    if banner is not None:
        lines.append(banner)
    for r in rows:
        h = max(t.shape[0] for t in r) + 8
        canvas = np.full((h, width, 3), 255, np.uint8)
        for k, t in enumerate(r):
            canvas[: t.shape[0], k * col_w : k * col_w + t.shape[1]] = t
        lines.append(canvas)
    return np.concatenate(lines, axis=0) if lines else np.full((10, width, 3), 255, np.uint8)


__all__ = ["contact_sheet"]
