"""`rig reconstruct`, `rig render`, `rig brdf export|plot` on small files through rig.cli.main."""

import numpy as np
import pytest

from capture.exr import read_exr, write_exr
from reconstruct import Environment, make_brdf, render, render_sphere_normals
from reconstruct.brdffile import export_merl, load_brdf
from reconstruct.merl import read_merl
from rig.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(0)
    env = rng.random((8, 16, 3)).astype(np.float32) ** 3 * 4
    normals = render_sphere_normals(20).astype(np.float32)
    image = render(make_brdf("lambert", albedo=(0.5, 0.4, 0.3)), normals, Environment(env))
    write_exr(d / "env.exr", env)
    write_exr(d / "normals.exr", normals)
    write_exr(d / "image.exr", image)
    return d


def test_reconstruct_then_render_reproduces_the_image(files, capsys):
    d = files
    # halfdiff: its function 0 is the Lambertian term, whose coefficient is the albedo
    rc = main(["reconstruct", "--image", str(d / "image.exr"), "--normals", str(d / "normals.exr"),
               "--env", str(d / "env.exr"), "--basis", "halfdiff", "--basis-param", "n_theta_h=6",
               "--out", str(d / "m.npz")])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "fit residual" in out and "non-zero coefficients" in out and "Plausibility" in out
    fitted = load_brdf(d / "m.npz")
    np.testing.assert_allclose(fitted.coefficients[:, 0], [0.5, 0.4, 0.3], rtol=1e-3)
    assert fitted.settings["input"]["image"].endswith("image.exr")
    assert "plausibility" in fitted.diagnostics
    rc = main(["render", "--brdf", str(d / "m.npz"), "--normals", str(d / "normals.exr"),
               "--env", str(d / "env.exr"), "--out", str(d / "again.exr")])  # fmt: skip
    assert rc == 0
    again, original = read_exr(d / "again.exr"), read_exr(d / "image.exr")
    np.testing.assert_allclose(again, original, rtol=2e-3, atol=1e-6)


def test_export_merl_and_render_it_and_plot(files):
    d = files
    if not (d / "m.npz").exists():
        assert main(["reconstruct", "--image", str(d / "image.exr"), "--normals",
                     str(d / "normals.exr"), "--env", str(d / "env.exr"), "--lambda", "0.001max",
                     "--out", str(d / "m.npz")]) == 0  # fmt: skip
    assert main(["brdf", "export", str(d / "m.npz"), "--format", "merl", "--out",
                 str(d / "m.binary")]) == 0  # fmt: skip
    merl = read_merl(d / "m.binary")
    wi = np.array([[0.3, 0.0, np.sqrt(1 - 0.09)]])
    np.testing.assert_allclose(merl.eval(wi, wi), load_brdf(d / "m.npz").eval(wi, wi), rtol=0.02)
    assert main(["render", "--brdf", str(d / "m.binary"), "--normals", str(d / "normals.exr"),
                 "--env", str(d / "env.exr"), "--out", str(d / "merl.exr")]) == 0  # fmt: skip
    assert read_exr(d / "merl.exr").shape == (20, 20, 3)
    assert main(["brdf", "plot", str(d / "m.npz"), "--size", "16", "--out",
                 str(d / "m.png")]) == 0  # fmt: skip
    assert (d / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _colourful(png_path):
    """Pixels of the figure's lower-left two thirds (the rendered spheres) with colour (not the
    grey of text, axes and background), and their mean RGB."""
    import cv2

    img = cv2.imread(str(png_path))[..., ::-1].astype(int)
    h, w = img.shape[:2]
    region = img[h // 2 :, : 2 * w // 3]
    mask = np.abs(region[..., 0] - region[..., 1]) + np.abs(region[..., 1] - region[..., 2]) > 30
    return int(mask.sum()), region[mask].mean(axis=0) if mask.any() else np.zeros(3)


def test_a_merl_file_renders_its_own_material_and_plots_it(files, tmp_path):
    """A glossy analytic BRDF, tabulated to .binary: `rig render` of the file matches the
    renderer's image of the analytic model (independent of the file reader), and the plot shows
    its spheres."""
    d = files
    glossy = make_brdf("blinn_phong", diffuse=(0.5, 0.3, 0.1), specular=(0.2, 0.2, 0.2),
                       exponent=30.0)  # fmt: skip
    export_merl(glossy, tmp_path / "g.binary")
    assert main(["render", "--brdf", str(tmp_path / "g.binary"), "--normals",
                 str(d / "normals.exr"), "--env", str(d / "env.exr"), "--out",
                 str(tmp_path / "g.exr"), "--progress", "none"]) == 0  # fmt: skip
    normals = read_exr(d / "normals.exr")
    truth = render(glossy, normals, Environment(read_exr(d / "env.exr")))
    mask = np.linalg.norm(normals, axis=2) >= 0.5
    rel = np.abs(read_exr(tmp_path / "g.exr") - truth)[mask] / truth[mask]
    # MERL's binning: median 0.19%, max 1.8% measured; 0.5% and 4% allowed (2.5x, 2x). A
    # Lambertian of any one colour is 40% off this material
    assert np.median(rel) < 0.005 and rel.max() < 0.04
    assert main(["brdf", "plot", str(tmp_path / "g.binary"), "--size", "16", "--out",
                 str(tmp_path / "g.png")]) == 0  # fmt: skip
    count, mean = _colourful(tmp_path / "g.png")
    # the two spheres fill ~98,000 coloured pixels (measured) of this warm material (R > G > B);
    # a blank or missing sphere leaves none
    assert count > 20_000 and mean[0] > mean[1] > mean[2]


def run_error(args, capsys):
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    return err


def test_bad_inputs_give_one_line_and_write_nothing(files, tmp_path, capsys):
    d = files
    small = tmp_path / "small.exr"
    write_exr(small, np.ones((10, 10, 3), np.float32))
    out = tmp_path / "m.npz"
    base = ["reconstruct", "--normals", str(d / "normals.exr"), "--env", str(d / "env.exr"),
            "--out", str(out)]  # fmt: skip
    err = run_error([*base, "--image", str(small)], capsys)
    assert "small.exr" in err and "must match" in err
    nan = tmp_path / "nan.exr"
    img = read_exr(d / "image.exr")
    img[10, 10] = np.nan
    write_exr(nan, img)
    err = run_error([*base, "--image", str(nan)], capsys)
    assert "nan.exr" in err and "NaN" in err
    empty = tmp_path / "empty.exr"
    write_exr(empty, np.zeros((20, 20, 3), np.float32))
    err = run_error(["reconstruct", "--image", str(d / "image.exr"), "--normals", str(empty),
                     "--env", str(d / "env.exr"), "--out", str(out)], capsys)  # fmt: skip
    assert "empty.exr" in err and "mask is empty" in err
    square = tmp_path / "square.exr"
    write_exr(square, np.ones((8, 8, 3), np.float32))
    err = run_error(["reconstruct", "--image", str(d / "image.exr"), "--normals",
                     str(d / "normals.exr"), "--env", str(square), "--out", str(out)], capsys)  # fmt: skip
    assert "square.exr" in err and "lat-long" in err
    grey = tmp_path / "grey.exr"
    write_exr(grey, np.ones((20, 20), np.float32))
    err = run_error([*base, "--image", str(grey)], capsys)
    assert "grey.exr" in err and "RGB" in err
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"nope")
    err = run_error([*base, "--image", str(junk)], capsys)
    assert "junk.exr" in err and "not a readable" in err
    err = run_error([*base, "--image", str(d / "image.exr"), "--lambda", "lots"], capsys)
    assert "lambda" in err
    err = run_error([*base, "--image", str(d / "image.exr"), "--basis-param", "bogus=1"], capsys)
    assert "halfdiff" in err
    assert not out.exists() and not list(tmp_path.glob("*.part"))
    err = run_error(["render", "--brdf", str(small), "--normals", str(d / "normals.exr"),
                     "--env", str(d / "env.exr"), "--out", str(tmp_path / "x.exr")], capsys)  # fmt: skip
    assert "unknown BRDF file type" in err
    err = run_error(["brdf", "export", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x")],
                    capsys)  # fmt: skip
    assert "no such BRDF file" in err
