"""The fixed conventions of DESIGN.md section 2: lat-long orientation, solid angles, frames."""

import numpy as np
import pytest

from reconstruct import (
    Environment,
    direction_to_latlong,
    half_diff,
    half_diff_to_io,
    io_angles,
    latlong_directions,
    latlong_solid_angles,
    normalize,
    tangent_frame,
    to_local,
)
from rig.errors import InputError


def texel_of(d, h=64):
    r, c = direction_to_latlong(np.asarray(d, float), h, 2 * h)
    return r / h, (c + 0.5) / (2 * h)


def test_latlong_orientation_matches_mitsuba_envmap():
    # row 0 is up (+Y); u = 0.5 looks toward +Z (the camera), u = 0.25 toward +X
    d = latlong_directions(64, 128)
    assert d[0, 0, 1] > 0.999
    v, u = texel_of([0, 0, 1])
    assert u == pytest.approx(0.5) and v == pytest.approx(0.5 - 0.5 / 64)
    _, u = texel_of([1, 0, 0])
    assert u == pytest.approx(0.25)
    _, u = texel_of([0, 0, -1])
    assert u == pytest.approx(0.0) or u == pytest.approx(1.0)


def test_direction_round_trip():
    d = latlong_directions(16, 32)
    r, c = direction_to_latlong(d, 16, 32)
    rr, cc = np.meshgrid(np.arange(16), np.arange(32), indexing="ij")
    np.testing.assert_allclose(r, rr, atol=1e-9)
    np.testing.assert_allclose(c, cc, atol=1e-9)


@pytest.mark.parametrize("h", [8, 64, 512])
def test_solid_angles_sum_to_sphere(h):
    # midpoint rule on sin(theta): relative error (pi/H)^2 / 24
    total = latlong_solid_angles(h, 2 * h).sum()
    assert total == pytest.approx(4 * np.pi, rel=(np.pi / h) ** 2 / 20)


@pytest.mark.parametrize("target", [16, 12, 7])
def test_downsample_preserves_energy_exactly(target):
    rng = np.random.default_rng(0)
    env = Environment(rng.gamma(1.0, size=(32, 64, 3)) * 10)
    small = env.downsample(target)
    assert small.radiance.shape == (target, 2 * target, 3)
    np.testing.assert_allclose(small.power(), env.power(), rtol=1e-12)


def test_downsample_keeps_constant_map_constant_up_to_quadrature():
    # texel solid angles use the midpoint sin(theta); a coarse texel's differs from the sum of its
    # fine texels' by O((pi/H)^2) relative, largest next to the poles
    env = Environment(np.full((64, 128, 3), 2.5))
    small = env.downsample(16).radiance
    np.testing.assert_allclose(small[2:-2], 2.5, rtol=(np.pi / 16) ** 2 / 8)
    np.testing.assert_allclose(small, 2.5, rtol=0.05)


def test_environment_rejects_non_latlong_shape():
    with pytest.raises(InputError, match=r"expected \(H, 2H, C\)"):
        Environment(np.ones((10, 10, 3)))


def test_rotated_y_moves_a_feature():
    env = np.zeros((32, 64, 3))
    env[15:17, 48, :] = 1.0  # a blob at u ~ 0.75 -> toward -X
    rot = Environment(env).rotated_y(np.pi / 2)
    # rotating -X by +90 deg about +Y gives +Z (u = 0.5)
    _, c = np.unravel_index(np.argmax(rot.radiance[..., 0]), (32, 64))
    assert abs((c + 0.5) / 64 - 0.5) < 2 / 64


def test_tangent_frame_is_orthonormal_right_handed():
    rng = np.random.default_rng(1)
    n = normalize(rng.normal(size=(1000, 3)))
    n[0] = [0, 0, -1]
    n[1] = [0, 0, 1]
    f = tangent_frame(n)
    np.testing.assert_allclose(
        f @ np.swapaxes(f, -1, -2), np.broadcast_to(np.eye(3), f.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(f), 1.0, atol=1e-12)
    np.testing.assert_allclose(to_local(f, n), np.tile([0, 0, 1.0], (1000, 1)), atol=1e-12)


def test_half_diff_round_trip_and_reciprocity():
    rng = np.random.default_rng(2)
    wi = normalize(rng.normal(size=(500, 3)) * [1, 1, 0.3] + [0, 0, 0.8])
    wo = normalize(rng.normal(size=(500, 3)) * [1, 1, 0.3] + [0, 0, 0.8])
    th, td, pd = half_diff(wi, wo)
    h = normalize(wi + wo)
    hphi = np.arctan2(h[:, 1], h[:, 0])
    wi2, wo2 = half_diff_to_io(th, td, pd, hphi)
    np.testing.assert_allclose(wi2, wi, atol=1e-10)
    np.testing.assert_allclose(wo2, wo, atol=1e-10)
    th2, td2, pd2 = half_diff(wo, wi)  # swapping adds pi to phi_d, theta_h and theta_d unchanged
    np.testing.assert_allclose(th2, th, atol=1e-10)
    np.testing.assert_allclose(td2, td, atol=1e-10)
    np.testing.assert_allclose(np.cos(pd2), -np.cos(pd), atol=1e-10)
    ti, to, pdd = io_angles(wi, wo)
    np.testing.assert_allclose(np.cos(ti), wi[:, 2], atol=1e-12)
    np.testing.assert_allclose(np.cos(to), wo[:, 2], atol=1e-12)
    assert np.all(np.abs(pdd) <= np.pi)
