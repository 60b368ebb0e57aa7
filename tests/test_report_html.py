"""The report page: self-contained, its in-page self-check really counts decoded images (checked
in headless Chromium), the contact sheet holds every figure."""

from __future__ import annotations

import re

import cv2
import numpy as np

from rig.report.contact_sheet import contact_sheet
from rig.report.html import Figure, Page, Section, image_png, render_page, tonemap
from tests.support.browser import check_page


def _png(colour, size=(40, 60)) -> bytes:
    img = np.zeros((*size, 3))
    img[...] = colour
    return image_png(img, exposure=1.0)


def _page(bad: bool = False) -> Page:
    figs = [Figure("red", _png((0.8, 0.1, 0.1)), "a red tile", [("value", "0.8")]),
            Figure("blue", _png((0.1, 0.1, 0.8)), "a blue tile")]  # fmt: skip
    if bad:
        figs.append(Figure("broken", b"\x89PNG\r\n\x1a\nnot really a png"))
    return Page("test page", "sub", (Section("tiles", "two tiles", figs, [("n", "2")]),))


def test_page_is_self_contained():
    text = render_page(_page())
    assert not re.search(r"""(src|href)=['"](https?:|//)""", text)
    assert text.count("<img") == 2 and text.count("data:image/png;base64,") == 2
    assert "<td>value</td><td>0.8</td>" in text


def test_browser_counts_decoded_images_and_screenshots(tmp_path):
    good, bad = tmp_path / "good.html", tmp_path / "bad.html"
    good.write_text(render_page(_page()), "utf-8")
    bad.write_text(render_page(_page(bad=True)), "utf-8")
    shot = tmp_path / "good.png"
    attrs = check_page(good, shot, height=600)
    assert attrs == {"errors": "0", "images": "2", "images-ok": "2", "ready": "1"}
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] == 1280
    # the red tile is on the screenshot: the page really rendered its embedded images
    red = (img[..., 2] > 150) & (img[..., 1] < 90) & (img[..., 0] < 90)
    assert red.sum() > 500
    attrs = check_page(bad, tmp_path / "bad.png", height=600)
    assert (attrs["images"], attrs["images-ok"]) == ("3", "2")


def test_contact_sheet_holds_every_figure_in_order():
    sheet = contact_sheet(_page(), width=600)
    assert sheet.dtype == np.uint8 and sheet.shape[1] == 600
    left, mid = sheet[:, :200], sheet[:, 200:400]
    assert (left[..., 0] > 150).sum() > 1000 and (left[..., 2] > 150).sum() < 100  # red first
    assert (mid[..., 2] > 150).sum() > 1000  # then blue


def test_tonemap_is_srgb_of_linear():
    lin = np.array([[[0.0, 0.0031308, 1.0]]])
    out = tonemap(lin, exposure=1.0)
    assert np.allclose(np.asarray(out, float).ravel() / (255.0 if out.dtype == np.uint8 else 1.0),
                       [0.0, 0.04045, 1.0], atol=2e-3)  # fmt: skip
