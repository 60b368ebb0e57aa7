"""MERL .binary: exact layout, bit-exact round trips, the reference lookup, format errors."""

import math

import numpy as np
import pytest

from reconstruct import CookTorrance, Lambert, half_diff_to_io
from reconstruct.merl import (
    FILE_BYTES,
    NO_DATA,
    SCALES,
    MerlBRDF,
    bin_centres,
    read_merl,
    tabulate_merl,
    write_merl,
)
from rig.errors import FormatError, InputError


# --- an independent scalar port of the reference BRDFRead.cpp lookup (Matusik et al.) --------
def _rotate(v, axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    dot = sum(a * b for a, b in zip(axis, v, strict=True)) * (1 - c)
    cross = (
        axis[1] * v[2] - axis[2] * v[1],
        axis[2] * v[0] - axis[0] * v[2],
        axis[0] * v[1] - axis[1] * v[0],
    )
    return [v[k] * c + axis[k] * dot + cross[k] * s for k in range(3)]


def _ref_index(theta_in, phi_in, theta_out, phi_out):
    vin = [math.sin(theta_in) * math.cos(phi_in), math.sin(theta_in) * math.sin(phi_in)]
    vin.append(math.cos(theta_in))
    vout = [math.sin(theta_out) * math.cos(phi_out), math.sin(theta_out) * math.sin(phi_out)]
    vout.append(math.cos(theta_out))
    half = [(a + b) / 2 for a, b in zip(vin, vout, strict=True)]
    ln = math.sqrt(sum(x * x for x in half))
    half = [x / ln for x in half]
    th, ph = math.acos(half[2]), math.atan2(half[1], half[0])
    diff = _rotate(_rotate(vin, (0, 0, 1), -ph), (0, 1, 0), -th)
    td, pd = math.acos(diff[2]), math.atan2(diff[1], diff[0])
    ih = 0 if th <= 0 else min(max(int(math.sqrt(th / (math.pi / 2) * 90 * 90)), 0), 89)
    idd = min(max(int(td / (math.pi * 0.5) * 90), 0), 89)
    if pd < 0:
        pd += math.pi
    ip = min(max(int(pd / math.pi * 360 / 2), 0), 179)
    return ip + idd * 180 + ih * 180 * 90


def _random_table(seed):
    rng = np.random.default_rng(seed)
    return rng.random((3, 90, 90, 180)) * 100


def test_file_layout_is_the_reference(tmp_path):
    table = _random_table(0)
    p = tmp_path / "m.binary"
    write_merl(p, table)
    raw = p.read_bytes()
    assert len(raw) == FILE_BYTES == 12 + 3 * 1_458_000 * 8
    assert np.frombuffer(raw[:12], "<i4").tolist() == [90, 90, 180]
    body = np.frombuffer(raw[12:], "<f8")
    # all red, then all green, then all blue; index = i_phid + 180 (i_thetad + 90 i_thetah)
    for c, ih, idd, ip in [(0, 0, 0, 0), (1, 3, 7, 11), (2, 89, 89, 179), (0, 45, 2, 100)]:
        assert body[c * 1_458_000 + ip + 180 * (idd + 90 * ih)] == table[c, ih, idd, ip]


def test_round_trip_is_bit_exact(tmp_path):
    table = _random_table(1)
    table[:, 80:] = -1.0  # no-data bins survive too
    p = tmp_path / "a.binary"
    write_merl(p, table)
    m = read_merl(p)
    assert m.table.dtype == np.float64
    assert np.array_equal(m.table, table)
    q = tmp_path / "b.binary"
    write_merl(q, m)
    assert q.read_bytes() == p.read_bytes()
    assert not m.valid[85].any() and m.valid[:80].all()
    assert [x.name for x in tmp_path.iterdir()] and not list(tmp_path.glob("*.part"))


def test_eval_matches_the_reference_lookup():
    table = _random_table(2)
    m = MerlBRDF(table, interpolation="nearest")
    rng = np.random.default_rng(3)
    n = 3000
    ti, to = rng.uniform(0, np.pi / 2, n), rng.uniform(0, np.pi / 2, n)
    pi_, po = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)

    def vec(t, p):
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)

    got = m.eval(vec(ti, pi_), vec(to, po))
    flat = table.reshape(3, -1)
    idx = np.array([_ref_index(*a) for a in zip(ti, pi_, to, po, strict=True)])
    np.testing.assert_array_equal(got, flat[:, idx].T * SCALES)
    # reciprocity of the lookup (phi_d folded into [0, pi))
    np.testing.assert_array_equal(m.eval(vec(to, po), vec(ti, pi_)), got)


def test_below_horizon_and_no_data_are_zero():
    # the reference's nearest lookup (the trilinear reader's no-data rule: test below)
    table = np.ones((3, 90, 90, 180))
    table[:, :, 10] = -1.0
    m = MerlBRDF(table, interpolation="nearest")
    th, td, pd = (a[5, 10, 3] for a in bin_centres())
    wi, wo = half_diff_to_io(th, td, pd)
    assert np.all(m.eval(wi, wo) == 0)
    th, td, pd = (a[5, 20, 3] for a in bin_centres())
    wi, wo = half_diff_to_io(th, td, pd)
    np.testing.assert_allclose(m.eval(wi, wo), SCALES)
    assert np.all(m.eval(wi * [1, 1, -1], wo) == 0)
    # a bin without data in one channel has no data: all three channels read 0, like `valid`
    table[1, 7, 30, 90] = -1.0
    m = MerlBRDF(table, interpolation="nearest")
    assert not m.valid[7, 30, 90] and m.valid[7, 30, 91]
    th, td, pd = (a[7, 30, 90:92] for a in bin_centres())
    wi, wo = half_diff_to_io(th, td, pd)
    np.testing.assert_array_equal(m.eval(wi, wo), [[0.0, 0.0, 0.0], SCALES])


@pytest.mark.parametrize(
    "brdf", [Lambert((0.2, 0.5, 0.7)), CookTorrance(0.05, (0.9, 0.5, 0.3), 0.25)], ids=str
)
def test_tabulate_write_read_eval_round_trip(tmp_path, brdf):
    m = tabulate_merl(brdf)
    p = tmp_path / "t.binary"
    write_merl(p, m)
    back = read_merl(p, interpolation="nearest")
    assert np.array_equal(back.table, m.table)
    # at every bin centre the tabulated BRDF returns the model's value (to rounding of x / s * s)
    th, td, pd = (a.reshape(-1)[::97] for a in bin_centres())
    wi, wo = half_diff_to_io(th, td, pd)
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    assert ok.sum() > 5000
    np.testing.assert_allclose(back.eval(wi[ok], wo[ok]), brdf.eval(wi[ok], wo[ok]), rtol=1e-14)
    # trilinear (the default) too, to the rounding of the centre's index coordinate (~1e-13)
    lin = read_merl(p)
    assert lin.interpolation == "trilinear"
    np.testing.assert_allclose(lin.eval(wi[ok], wo[ok]), brdf.eval(wi[ok], wo[ok]), rtol=1e-9)
    assert np.all(back.table.reshape(3, -1)[:, ::97][:, ~ok] == NO_DATA)
    if isinstance(brdf, Lambert):
        # a constant BRDF: every bin with data holds albedo / pi
        sel = back.valid
        np.testing.assert_allclose(
            back.table[:, sel] * SCALES[:, None],
            np.broadcast_to(np.array([[0.2], [0.5], [0.7]]) / np.pi, (3, sel.sum())),
            rtol=1e-14,
        )


def test_format_errors_name_the_file(tmp_path):
    good = tmp_path / "good.binary"
    write_merl(good, np.zeros((3, 90, 90, 180)))
    raw = good.read_bytes()
    short = tmp_path / "short.binary"
    short.write_bytes(raw[:-8])
    with pytest.raises(FormatError, match=r"short\.binary: MERL file is 34992004 bytes"):
        read_merl(short)
    tiny = tmp_path / "tiny.binary"
    tiny.write_bytes(raw[:5])
    with pytest.raises(FormatError, match=r"tiny\.binary: MERL file too short"):
        read_merl(tiny)
    bad = tmp_path / "bad.binary"
    bad.write_bytes(np.array([90, 180, 90], "<i4").tobytes() + raw[12:])
    with pytest.raises(FormatError, match=r"bad\.binary: MERL header dimensions \(90, 180, 90\)"):
        read_merl(bad)
    with pytest.raises(InputError, match=r"missing\.binary: no such MERL"):
        read_merl(tmp_path / "missing.binary")
    with pytest.raises(FormatError, match=r"shape \(3, 90, 90\)"):
        write_merl(tmp_path / "x.binary", np.zeros((3, 90, 90)))
    nan = np.zeros((3, 90, 90, 180))
    nan[0, 0, 0, 0] = np.nan
    with pytest.raises(FormatError, match="NaN"):
        write_merl(tmp_path / "y.binary", nan)
    assert not (tmp_path / "x.binary").exists() and not (tmp_path / "y.binary").exists()


def test_tabulated_lambert_renders_like_the_model():
    # A constant BRDF tabulated: every looked-up bin holds albedo / pi except the near-horizon
    # bins whose centre lies below the horizon (no data -> 0). So the tabulated render can only
    # fall short of the analytic one, and only by the small cosine-weighted share of those bins.
    from reconstruct import Environment, render, render_sphere_normals

    rng = np.random.default_rng(5)
    env = Environment(rng.random((16, 32, 3)) + 0.5)
    n = render_sphere_normals(16)
    lam = Lambert((0.3, 0.6, 0.9))
    a, b = render(tabulate_merl(lam), n, env), render(lam, n, env)
    assert np.all(a <= b * (1 + 1e-12))
    ins = np.linalg.norm(n, axis=-1) > 0.5
    assert np.all(a[ins] >= 0.98 * b[ins])


# --- the trilinear reader --------------------------------------------------------------------
def _hemisphere(rng, n):
    z, p = rng.uniform(0, 1, n), rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(p), s * np.sin(p), z], -1)


def test_trilinear_is_linear_in_the_warped_index_space():
    # A table linear in the bin indices (i_thetah, i_thetad) reads back exactly that linear
    # function of the continuous coordinates sqrt(theta_h / (pi/2)) 90 - 0.5 and
    # theta_d / (pi/2) 90 - 0.5 (closed form here, not the module's), wherever no clamp acts.
    i, j, _ = np.meshgrid(np.arange(90), np.arange(90), np.arange(180), indexing="ij")
    table = np.stack([1.0 + 2.0 * i + 0.5 * j, 3.0 + j, 200.0 - i]).astype(float)
    m = MerlBRDF(table)
    rng = np.random.default_rng(7)
    th = (rng.uniform(0.5, 89.5, 4000) / 90) ** 2 * (np.pi / 2)  # between the first, last centres
    td = rng.uniform(0.5, 89.5, 4000) / 90 * (np.pi / 2)
    pd = rng.uniform(-np.pi, np.pi, 4000)
    wi, wo = half_diff_to_io(th, td, pd)
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    uh = np.sqrt(th / (np.pi / 2)) * 90 - 0.5
    ud = td / (np.pi / 2) * 90 - 0.5
    want = np.stack([1.0 + 2.0 * uh + 0.5 * ud, 3.0 + ud, 200.0 - uh], -1) * SCALES
    # (angles round-trip through directions to ~1e-12 rad; the sqrt warp amplifies it near 0)
    np.testing.assert_allclose(m.eval(wi[ok], wo[ok]), want[ok], rtol=1e-9, atol=1e-10)
    # the nearest lookup reads the bins' floor values, up to half a bin away
    near = m.with_interpolation("nearest").eval(wi[ok], wo[ok]) / SCALES
    assert np.abs(near[:, 2] - want[ok][:, 2] / SCALES[2]).max() > 0.4


def test_trilinear_wraps_phi_d_and_skips_no_data_corners():
    table = np.full((3, 90, 90, 180), 10.0)
    table[:, :, :, 0], table[:, :, :, 179] = 20.0, 40.0
    m = MerlBRDF(table)
    th, td = (40.5 / 90) ** 2 * (np.pi / 2), 30.5 / 90 * (np.pi / 2)  # centres in h and d
    # phi_d = 0 lies halfway between the centres of bins 179 and 0 (period pi: reciprocity)
    wi, wo = half_diff_to_io(th, td, 0.0)
    np.testing.assert_allclose(m.eval(wi, wo), 30.0 * SCALES, rtol=1e-9)
    wi, wo = half_diff_to_io(th, td, -0.25 / 180 * np.pi)  # a quarter bin below: 3/4 of 179's
    np.testing.assert_allclose(m.eval(wi, wo), 35.0 * SCALES, rtol=1e-9)
    # a corner without data (one channel negative) gets no weight; the rest are renormalised
    table = np.full((3, 90, 90, 180), 10.0)
    table[1, 41, 31, 100] = -1.0
    table[:, 41, 30, 100] = 30.0
    m = MerlBRDF(table)
    th, td, pd = (41.0 / 90) ** 2 * (np.pi / 2), 31.0 / 90 * (np.pi / 2), 100.5 / 180 * np.pi
    wi, wo = half_diff_to_io(th, td, pd)  # halfway in h and d: corners (40|41, 30|31, 100)
    # weights 1/4 each over 3 valid corners with data 10, 30, 10 -> (10 + 30 + 10) / 3
    np.testing.assert_allclose(m.eval(wi, wo), 50.0 / 3 * SCALES, rtol=1e-9)
    # all 8 corners without data: 0, like the nearest lookup of a no-data bin
    table[:, 40:42, 30:32, 100:102] = -1.0
    m = MerlBRDF(table)
    wi, wo = half_diff_to_io(th, td, 101.0 / 180 * np.pi)
    assert np.all(m.eval(wi, wo) == 0.0)
    with pytest.raises(InputError, match="interpolation 'cubic' is not known; valid: trilinear"):
        MerlBRDF(table, interpolation="cubic")


def test_table_of_a_smooth_brdf_reads_within_one_percent_of_its_source():
    # The plastic (rig's principled model), rho cos(theta_i) at uniform random direction
    # pairs with theta_i < 80 deg: trilinear 0.84% measured (1% allowed: the bound);
    # the nearest lookup 9.4% (more than 5% checked, so the test is not vacuous).
    from reconstruct.principled import Principled

    src = Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5)
    m = tabulate_merl(src)
    rng = np.random.default_rng(0)
    wi, wo = _hemisphere(rng, 200_000), _hemisphere(rng, 200_000)
    sel = wi[:, 2] > np.cos(np.radians(80))
    wi, wo = wi[sel], wo[sel]
    ref = src.eval(wi, wo) * wi[:, 2:]

    def err(brdf):
        return np.linalg.norm(brdf.eval(wi, wo) * wi[:, 2:] - ref) / np.linalg.norm(ref)

    assert err(m) < 0.01
    assert err(m.with_interpolation("nearest")) > 0.05
