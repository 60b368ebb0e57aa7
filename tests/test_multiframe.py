"""Multi-frame measurements: streamed normal equations, the stacked/streamed modes, the fit."""

import numpy as np
import pytest

from reconstruct.bases import make_basis
from reconstruct.brdf import make_brdf
from reconstruct.envmap import Environment, PointLights
from reconstruct.multiframe import (
    GRAZING_THETA_D_DEG,
    Frame,
    NormalEquations,
    accumulate,
    accumulate_folds,
    choose_mode,
    fit_frames,
    frames_basis,
    lighting_signature,
    select_by_novelty,
    stack_rows,
    theta_d_reach,
    tree_split,
    tree_sum,
    turntable_frame,
)
from reconstruct.render import render, render_sphere_normals
from reconstruct.system import assemble
from rig.errors import ConfigError, InputError

BASIS = make_basis("halfdiff", n_theta_h=8, n_theta_d=2, n_phi_d=1)


def led_directions(n=16):
    """n LEDs on two rings (20 and 50 deg elevation) of the front hemisphere dome."""
    el = np.repeat(np.radians([20.0, 50.0]), n // 2)
    az = np.tile(np.linspace(0, 2 * np.pi, n // 2, endpoint=False), 2)
    return np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)


@pytest.fixture(scope="module")
def sphere():
    nm = render_sphere_normals(20)
    return nm, nm[np.linalg.norm(nm, axis=2) > 0.5]


@pytest.fixture(scope="module")
def x_true():
    x = np.zeros(BASIS.n_functions)
    x[0], x[[3, 5, 9]] = 0.3, [0.5, 0.2, 0.1]
    return x


@pytest.fixture(scope="module")
def led_frames(sphere, x_true):
    """16 single-LED frames whose pixels are exactly A x_true (a known point of the basis)."""
    _, normals = sphere
    frames = []
    for k, d in enumerate(led_directions()):
        lights = PointLights(d[None], np.array([[1.0, 0.8, 0.6]]))
        A = assemble(BASIS, normals, None, lights)
        frames.append(Frame((A @ x_true).T, normals, lights, weight=1.0 + 0.25 * k, name=f"{k}"))
    return frames


def test_streamed_normal_equations_equal_stacked_products(led_frames):
    A, b = stack_rows(led_frames, BASIS)  # rows already scaled by sqrt(weight)
    ref = NormalEquations.from_rows(A, b)
    for batch in (1, 3, 16):
        ne = accumulate(led_frames, BASIS, batch_size=batch, chunk_pixels=100)
        assert ne.n_rows == A.shape[1] == sum(f.n_pixels for f in led_frames)
        assert ne.n_frames == 16
        scale = np.abs(ref.ata).max()
        np.testing.assert_allclose(ne.ata, ref.ata, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(ne.atb, ref.atb, rtol=1e-12)
        np.testing.assert_allclose(ne.btb, ref.btb, rtol=1e-12)


def test_frame_weight_scales_its_normal_equations(led_frames):
    f = led_frames[0]
    heavy = Frame(f.pixels, f.normals, f.lighting, weight=4.0)
    light = Frame(f.pixels, f.normals, f.lighting, weight=1.0)
    a, b = accumulate([heavy], BASIS), accumulate([light], BASIS)
    np.testing.assert_allclose(a.ata, 4 * b.ata, rtol=1e-14)
    np.testing.assert_allclose(a.btb, 4 * b.btb, rtol=1e-14)


def test_normal_equations_residual_matches_rows(led_frames, x_true):
    A, b = stack_rows(led_frames[:3], BASIS)
    ne = NormalEquations.from_rows(A, b)
    x = np.stack([x_true * 0.9, x_true, x_true * 1.1])
    direct = np.sum((np.einsum("cpj,cj->cp", A, x) - b) ** 2, axis=1)
    np.testing.assert_allclose(ne.residual_sq(x), direct, rtol=1e-8, atol=1e-12 * ne.btb.max())


def test_folds_sum_to_the_total(led_frames):
    folded = accumulate_folds(led_frames, BASIS, n_folds=4, batch_size=5)
    assert folded.by == "frame"
    total = accumulate(led_frames, BASIS, batch_size=5)
    np.testing.assert_allclose(folded.total.ata, total.ata, rtol=1e-13)
    # frame i is in fold i mod 4: fold 1 holds frames 1, 5, 9, 13
    only = accumulate([led_frames[i] for i in (1, 5, 9, 13)], BASIS)
    np.testing.assert_allclose(folded.folds[1].ata, only.ata, rtol=1e-13)
    # fewer frames than folds: interleaved pixels, each fold about a quarter of the rows
    few = accumulate_folds(led_frames[:2], BASIS, n_folds=4)
    assert few.by == "pixel"
    assert [f.n_rows for f in few.folds] == [
        sum(len(range(k, f.n_pixels, 4)) for f in led_frames[:2]) for k in range(4)
    ]


class Leaf:
    """Records the shape of a summation tree: a + b -> (a, b)."""

    def __init__(self, t):
        self.t = t

    def __add__(self, other):
        return Leaf((self.t, other.t))


def recursive_tree(items):
    if len(items) == 1:
        return items[0]
    m = tree_split(len(items))
    return (recursive_tree(items[:m]), recursive_tree(items[m:]))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7, 8, 13])
def test_streaming_tree_is_the_fixed_recursive_tree(n):
    assert tree_sum(Leaf(i) for i in range(n)).t == recursive_tree(list(range(n)))


@pytest.mark.parametrize("lam", ["1e-6max", "auto"])
def test_streamed_and_stacked_modes_give_the_same_fit(led_frames, x_true, lam):
    kw = {"lam": lam, "tol": 1e-10, "n_folds": 4}
    stacked = fit_frames(led_frames, BASIS, mode="stacked", **kw)
    streamed = fit_frames(led_frames, BASIS, mode="streamed", batch_size=3, **kw)
    assert stacked.choice.mode == "stacked" and streamed.choice.mode == "streamed"
    assert stacked.lambda_fraction == streamed.lambda_fraction
    np.testing.assert_allclose(stacked.lam, streamed.lam, rtol=1e-10)
    np.testing.assert_allclose(streamed.coefficients, stacked.coefficients, rtol=0, atol=1e-8)
    np.testing.assert_allclose(streamed.relative_residual, stacked.relative_residual, atol=1e-7)
    # the data are exactly A x_true with x_true >= 0: a tiny lambda recovers it
    np.testing.assert_allclose(stacked.coefficients, np.stack([x_true] * 3), atol=1e-4)
    if lam == "auto":
        assert stacked.cv_error.shape == (3, len(stacked.lambda_grid))
        assert stacked.diagnostics()["cv_by"] == "frame"


def test_auto_mode_follows_the_memory_limit(led_frames):
    n_rows = sum(f.n_pixels for f in led_frames)
    big = choose_mode(n_rows, BASIS.n_functions, 3, memory_limit=1 << 30)
    small = choose_mode(n_rows, BASIS.n_functions, 3, memory_limit=1 << 10)
    assert big.mode == "stacked" and "<= limit" in big.reason
    assert small.mode == "streamed" and "> limit" in small.reason
    assert f"{n_rows:,} rows" in small.reason
    fit = fit_frames(led_frames, BASIS, lam="1e-4max", memory_limit=1 << 10)
    assert fit.choice.mode == "streamed"
    assert fit.diagnostics()["mode_reason"] == fit.choice.reason
    with pytest.raises(ConfigError, match="valid modes: auto, stacked, streamed"):
        choose_mode(10, 3, 3, mode="fast")


def test_lambertian_light_stage_predicts_novel_lighting(sphere):
    """Frames rendered by the renderer (independent of the system matrix) of a Lambertian
    sphere under 16 LEDs, fitted, then predicted under a uniform environment of radiance L: the
    closed form is albedo x L everywhere (to the 32x64 map's quadrature error, ~1e-3), and the
    renderer's own image of the true BRDF agrees to the fit's residual."""
    nm, normals = sphere
    albedo = np.array([0.8, 0.5, 0.2])
    brdf = make_brdf("lambert", albedo=albedo)
    frames = []
    for d in led_directions():
        lights = PointLights(d[None], np.array([[2.0, 2.0, 2.0]]))
        frames.append(Frame.from_image(render(brdf, nm, lights), nm, lights))
    fit = fit_frames(frames, BASIS, lam="1e-7max", mode="streamed", tol=1e-10)
    assert fit.relative_residual.max() < 1e-5
    env = Environment(np.full((32, 64, 3), 1.5))
    pred = np.einsum("cpj,cj->pc", assemble(BASIS, normals, None, env), fit.coefficients)
    np.testing.assert_allclose(pred, render(brdf, normals, env), rtol=1e-5)
    np.testing.assert_allclose(pred, np.broadcast_to(albedo * 1.5, pred.shape), rtol=2e-3)


def test_turntable_frame_equals_the_world_frame_view(sphere):
    """Object turned by a multiple of the map's texel width: the environment rotated into the
    object's frame gives the same rows as the world normals under the fixed environment."""
    _, normals = sphere
    rng = np.random.default_rng(3)
    env = Environment(rng.uniform(0.2, 1.0, size=(8, 16, 3)))
    angle = 3 * 360.0 / 16
    a = np.radians(angle)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pixels = np.ones((len(normals), 3))
    obj = turntable_frame(pixels, normals, env, angle)
    world = Frame(pixels, normals @ rot.T, env)
    A_obj, _ = stack_rows([obj], BASIS)
    A_world, _ = stack_rows([world], BASIS)
    np.testing.assert_allclose(A_obj, A_world, rtol=1e-9, atol=1e-12)


def test_novelty_selection_drops_repeated_lighting():
    dirs = led_directions(8)
    lights = [PointLights(dirs[k % 4][None], np.ones((1, 3))) for k in range(12)]
    sig = np.stack([lighting_signature(light) for light in lights])
    assert list(select_by_novelty(sig, min_novelty=0.05)) == [0, 1, 2, 3]
    assert len(select_by_novelty(sig, max_frames=2)) == 2
    env = Environment(np.ones((8, 16, 3)))
    assert np.linalg.norm(lighting_signature(env)) == pytest.approx(1.0)


def test_bad_frames_get_clear_errors(sphere):
    nm, normals = sphere
    lights = PointLights(np.array([[0, 0, 1.0]]), np.ones((1, 3)))
    with pytest.raises(InputError, match=r"frame 'f': pixels .* and normals .* do not match"):
        Frame(np.ones((3, 3)), normals, lights, name="f")
    with pytest.raises(InputError, match="NaN"):
        Frame(np.full((len(normals), 3), np.nan), normals, lights)
    with pytest.raises(InputError, match=r"1 channel.*lighting has 3"):
        Frame(np.ones((len(normals), 1)), normals, lights)
    with pytest.raises(InputError, match="weight"):
        Frame(np.ones((len(normals), 3)), normals, lights, weight=0)
    with pytest.raises(InputError, match="differ in size"):
        Frame.from_image(np.ones((5, 5, 3)), nm, lights)
    with pytest.raises(InputError, match="empty mask"):
        Frame.from_image(np.ones((4, 4, 3)), np.zeros((4, 4, 3)), lights)
    with pytest.raises(InputError, match="no frames"):
        fit_frames([], BASIS)
    with pytest.raises(ConfigError, match="lambda"):
        fit_frames([Frame(np.ones((len(normals), 3)), normals, lights)], BASIS, lam="much")


def _lit(normals, direction, views=None):
    lights = PointLights(np.asarray(direction)[None], [[1.0, 1.0, 1.0]])
    return Frame(np.ones((len(normals), 3)), normals, lights, views=views)


def test_theta_d_reach_is_half_the_widest_light_to_view_angle(sphere):
    _, normals = sphere
    for gamma in (30.0, 100.0, 170.0):
        g = np.radians(gamma)
        frames = [_lit(normals, [0.0, np.sin(g), np.cos(g)]), _lit(normals, [0.0, 0.0, 1.0])]
        assert theta_d_reach(frames) == pytest.approx(gamma / 2, abs=1e-9)
    # a view turned toward the light shrinks the angle: light at +X, view 30 deg from +X
    v = np.array([np.cos(np.radians(30)), 0.0, np.sin(np.radians(30))])
    assert theta_d_reach([_lit(normals, [1.0, 0, 0], views=v)]) == pytest.approx(15.0, abs=1e-9)
    # environment texels below 1% of the strongest one's power are not "observed"
    radiance = np.full((4, 8, 3), 1e-4)
    d = Environment(radiance).directions
    front = int(np.argmax(d[:, 2]))  # texel closest to the view
    radiance.reshape(-1, 3)[front] = 1.0
    env = Environment(radiance)
    w = env.weighted.mean(axis=1)
    assert np.all(w[np.arange(len(w)) != front] < 0.01 * w[front])
    want = 0.5 * np.degrees(np.arccos(d[front, 2]))
    assert theta_d_reach([Frame(np.ones((len(normals), 3)), normals, env)]) == pytest.approx(want)


def test_multiframe_default_basis_follows_the_theta_d_reach(sphere):
    _, normals = sphere
    az = np.radians(np.linspace(-60, 60, 16))
    el = np.radians(30.0)
    front = [_lit(normals, [np.cos(el) * np.sin(a), np.sin(el), np.cos(el) * np.cos(a)])
             for a in az]  # fmt: skip
    assert theta_d_reach(front) < GRAZING_THETA_D_DEG
    narrow = frames_basis(front)
    assert (narrow.name, narrow.n_theta_d, narrow.n_phi_d) == ("halfdiff", 4, 2)
    back = [*front, _lit(normals, [0.0, np.sin(el), -np.cos(el)])]  # behind the object
    assert theta_d_reach(back) == pytest.approx(90 - 15, abs=1e-9)
    wide = frames_basis(back)
    assert (wide.name, wide.theta_d, wide.n_theta_d, wide.n_phi_d) == ("halfdiff_td", "hat", 7, 2)
    # hats 90/7 deg apart on [90/7, 90] deg, constant below (issue 22: theta_d < 10 deg unobserved)
    assert wide.theta_d_min_deg == pytest.approx(90.0 / 7)
    assert wide.cos_floor == 0.02
    # one frame: the single-image default, unchanged
    assert frames_basis(back[:1]).params == make_basis("halfdiff").params
    # fit_frames(basis="auto") fits in that basis and records it like any basis
    fit = fit_frames(back, "auto", lam="1e-3max", tol=1e-3)
    assert fit.basis.params == wide.params and fit.coefficients.shape == (3, wide.n_functions)
    settings = fit.brdf.settings
    assert settings["basis"] == "halfdiff_td" and settings["basis_params"] == wide.params
    assert (
        fit_frames(front[:4], "halfdiff", lam="1e-3max").basis.params
        == make_basis("halfdiff").params
    )
