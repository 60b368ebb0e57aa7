"""Issue 14 fast paths against the exact ones: the compiled paper-basis rows, the compiled render
of fitted BRDFs, the reflectance map and the compressed environment quadrature."""

import numpy as np
import pytest

from reconstruct import Environment, PointLights
from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights
from reconstruct.system import _assemble_paper, _assemble_paper_numpy, _prepare


def random_normals(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("lighting", ["env", "points", "near"])
@pytest.mark.parametrize("views", ["ortho", "perspective"])
def test_compiled_paper_rows_equal_the_numpy_rows(lighting, views):
    rng = np.random.default_rng(4)
    n = random_normals(rng, 40)
    n[0] = (0.0, 0.0, 1.0)  # light = view = normal below: the cos phi_d pole
    v = None if views == "ortho" else random_normals(rng, 40)
    light = {
        "env": Environment(rng.random((8, 16, 3))),
        "points": PointLights(np.vstack([[0, 0, 1.0], random_normals(rng, 5)]), rng.random((6, 3))),
        "near": NearLights(random_normals(rng, 5), rng.random((5, 3)), np.zeros(3)),
    }[lighting]
    pts = 0.05 * n if lighting == "near" else None
    basis = make_basis("paper", n_bands=7, n_cosines=6)
    args = _prepare(n, v, light, None, None, pts)
    ref = _assemble_paper_numpy(basis, *args, np.float64, None)
    fast = _assemble_paper(basis, *args, np.float64, 9)
    assert np.abs(ref).max() > 0.05
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
