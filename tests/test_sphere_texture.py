"""Camera-grid maps resampled onto the sphere's texture, and the Mitsuba / glTF exports that carry
it (issue 12: the spatially varying material's maps in the exports)."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.principled import Principled
from reconstruct.sphere_texture import (
    MIN_NDOTV,
    direction_uv,
    resample_views,
    texel_directions,
)
from rig.errors import InputError
from rig.exporters import texture_file_for, write_material
from rig.exporters.texture import AlbedoTexture, texture_png

#: the albedo pattern on the sphere: c0 + C d (d the object-frame direction), C of full rank so
#: any mix-up of axes, angles or texture orientation shows
C0 = np.array([0.5, 0.4, 0.45])
C = np.array([[0.2, 0.1, -0.15], [0.05, -0.2, 0.1], [-0.1, 0.15, 0.2]])
SIZE = 40  # camera pixels across the sphere (pixel pitch H = 2 / SIZE in normal units)
H = 2 / SIZE
AXIS = np.array([0.1, 1.0, 0.05]) / np.linalg.norm([0.1, 1.0, 0.05])  # a calibrated, tilted axis
ANGLES = (0.0, 120.0)
TEX_HEIGHT = 24


def pattern(d):
    return C0 + d @ C.T


def object_to_world(angle_deg):
    """The turntable's rotation, written independently of the module (scipy's rotation vector)."""
    return Rotation.from_rotvec(AXIS * np.radians(angle_deg)).as_matrix()


def camera_view(angle_deg, size=SIZE):
    """(world normals, albedo map) of the unit sphere in the orthographic camera of DESIGN.md:
    pixel centres x, y in [-1, 1], n = (x, y, sqrt(1 - r^2)), albedo = pattern(R^T n)."""
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    inside = x * x + y * y < 1
    n = np.zeros((size, size, 3))
    n[inside] = np.stack([x[inside], y[inside], np.sqrt(1 - x[inside] ** 2 - y[inside] ** 2)], -1)
    albedo = np.zeros((size, size, 3))
    albedo[inside] = pattern(n[inside] @ object_to_world(angle_deg))
    return n, albedo


@pytest.fixture(scope="module")
def views():
    return [(*camera_view(a), a) for a in ANGLES]


@pytest.fixture(scope="module")
def texture(views):
    return resample_views(views, AXIS, TEX_HEIGHT)


def test_turntable_rotation_is_the_simulated_turntables():
    from reconstruct.sphere_texture import turntable_rotation
    from sim.scene import rotation_y

    np.testing.assert_allclose(turntable_rotation([0, 1, 0], 37.0), rotation_y(37.0), atol=1e-15)
    np.testing.assert_allclose(turntable_rotation(AXIS, 120.0), object_to_world(120.0),
                               atol=1e-15)  # fmt: skip


def test_texel_directions_invert_direction_uv():
    d = texel_directions(6, 12)
    uv = direction_uv(d)
    i, j = np.meshgrid(np.arange(6), np.arange(12), indexing="ij")
    np.testing.assert_allclose(uv[..., 0], (j + 0.5) / 12, atol=1e-14)
    np.testing.assert_allclose(uv[..., 1], (i + 0.5) / 6, atol=1e-14)
    # row 0, col 3: theta = pi / 12, phi = 7 pi / 12 (u = 0.25 faces +X, u = 0 and v = 0.5 +Z)
    t, p = np.pi / 12, 7 * np.pi / 12
    want = [np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)]
    np.testing.assert_allclose(d[0, 3], want, atol=1e-15)


def interpolation_bound(seen):
    """(per-texel bound (H, 2H, 3) of |texture - pattern| where ``seen``, the texels where it is
    tight, the texels some view sees well inside its outline) of `resample_views` on ANGLES."""
    d = texel_directions(TEX_HEIGHT, 2 * TEX_HEIGHT)
    num = np.zeros((*d.shape[:2], 3))
    wsum = np.zeros(d.shape[:2])
    largest = np.zeros((*d.shape[:2], 3))
    inner = np.zeros(d.shape[:2], bool)
    near_outline = np.zeros(d.shape[:2], bool)
    for a in ANGLES:
        R = object_to_world(a)
        n = d @ R.T
        rho = np.hypot(n[..., 0], n[..., 1])
        faces = n[..., 2] >= MIN_NDOTV
        grid = rho <= 1 - 3 * H
        inner |= faces & grid
        near_outline |= faces & ~grid
        z_min = np.sqrt(np.clip(1 - (rho + np.sqrt(2) * H) ** 2, 1e-12, None))
        g_z = np.abs((C @ R.T)[:, 2])
        bound = np.where(grid[..., None], g_z * H**2 / (4 * z_min[..., None] ** 3), g_z)
        w = np.where(faces, n[..., 2], 0.0)
        num += w[..., None] * bound
        wsum += w
        largest = np.maximum(largest, np.where(faces[..., None], bound, 0.0))
    mean = num / np.maximum(wsum, 1e-300)[..., None]
    bound = np.where(near_outline[..., None], largest, mean)
    return bound, seen & ~near_outline, inner


def test_resampled_texture_equals_the_pattern_within_the_interpolation_bound(texture):
    """Per view the map is interpolated linearly over triangles of pixel normals (x, y). With
    world normal n = R d the map is c0 + G n, G = C R^T: its x, y part is linear (exact), the
    error is |G[:, 2]| |z - I z| with z = sqrt(1 - x^2 - y^2). On a grid triangle (legs H,
    circumradius H / sqrt 2) linear interpolation errs by at most M R^2 / 2 (Waldron 1998),
    M = 1 / z_min^3 the largest |second derivative| of z: |G[:, 2]| H^2 / (4 z_min^3), z_min over
    the triangle (within sqrt 2 H of the texel), where rho = |(x, y)| <= 1 - 3 H (whole grid
    squares: the triangulation there is the grid's); nearer the outline, where the hull's
    triangles may be long, |G[:, 2]| (z and its interpolant both lie in [0, 1]). The n . v
    weighted mean of the views (those with n . v >= MIN_NDOTV) errs by at most the weighted mean
    of their bounds; where a view sees the texel near its outline (it may fall outside that view's pixels, weight 0) by at most
    the largest bound of the views facing it."""
    d = texel_directions(TEX_HEIGHT, 2 * TEX_HEIGHT)
    bound, tight, inner = interpolation_bound(texture.seen)
    err = np.abs(texture.values - pattern(d))
    assert np.all(err[texture.seen] <= bound[texture.seen] + 1e-12)
    assert np.all(texture.seen[inner])
    assert tight.mean() > 0.2 and bound[tight].max() < 5e-3
    # no view sees the texel at n . v >= MIN_NDOTV: unseen (alpha 0), weight 0
    unseen_by_all = np.all([(d @ object_to_world(a).T)[..., 2] < MIN_NDOTV for a in ANGLES], 0)
    assert unseen_by_all.any() and not texture.seen[unseen_by_all].any()
    assert np.all(texture.weight[unseen_by_all] == 0)


def test_unseen_texels_take_the_nearest_seen_texels_value(texture):
    d = texel_directions(TEX_HEIGHT, 2 * TEX_HEIGHT)
    seen_d, seen_v = d[texture.seen], texture.values[texture.seen]
    for k in np.flatnonzero(~texture.seen.ravel())[::7]:
        nearest = np.argmax(seen_d @ d.reshape(-1, 3)[k])  # great-circle nearest = largest cosine
        np.testing.assert_array_equal(texture.values.reshape(-1, 3)[k], seen_v[nearest])


def test_bad_inputs_are_clear_errors(views):
    with pytest.raises(InputError, match="texture: height 1 is not allowed; use >= 2 texels"):
        resample_views(views, AXIS, 1)
    n, albedo, a = views[0]
    with pytest.raises(InputError, match=r"view at 0 deg has maps .* must share the pixel grid"):
        resample_views([(n, albedo[:-1], a)], AXIS, 8)
    with pytest.raises(InputError, match="no view sees any texel"):
        resample_views([(np.zeros_like(n), albedo, a)], AXIS, 8)


LAMBERTIAN = Principled(base_color=(0.6, 0.5, 0.4), specular_weight=0.0)
FIXED_PARAMS = {"base_color": (0.6, 0.5, 0.4), "metallic": 0.0, "roughness": 0.5, "eta": 1.5,
                "spec_tint": 0.0, "clearcoat": 0.0, "clearcoat_gloss": 0.5}  # fmt: skip


@pytest.fixture()
def fixed_projection(monkeypatch):
    """The principled projection (seconds of Mitsuba renders, tested in test_exporters.py) is not
    what these tests are about: fixed parameters."""
    import rig.exporters.mitsuba as mitsuba_writer

    monkeypatch.setattr(mitsuba_writer, "principled_params", lambda m: (dict(FIXED_PARAMS), 0.0))


def test_mitsuba_scene_renders_the_camera_view_albedo_back(tmp_path, views, fixed_projection):
    """The exported sphere (object frame = the turntable at angle 0) seen by the camera at +Z
    gives, in Mitsuba's albedo AOV, the 0-degree camera-view map the texture was made from.
    Tolerance per pixel (n_z >= 0.5): the resampling bound above at a 64-texel texture (<= 0.0011
    there), Mitsuba's bilinear texel lookup of c0 + C d (|C_c| (dtheta^2 + dphi^2) / 8 =
    |C_c| pi^2 / (4 * 64^2) < 2e-4), the box pixel footprint (the x, y parts average exactly,
    z's curvature |c_z| H^2 / (12 z^3) < 1e-3) and 4 standard deviations of the mean of 256
    samples whose spread is at most |C_c| H / z (4 * 0.016 / 16 = 0.004): 0.0065 in all."""
    from sim.mitsuba import _mi

    mi = _mi()
    tex = resample_views(views, AXIS, 64)
    albedo_tex = AlbedoTexture(tex.values.astype(np.float32), tex.seen, "test pattern")
    path = write_material(LAMBERTIAN, "mitsuba", tmp_path / "m.xml", texture=albedo_tex)
    assert texture_file_for(path).is_file()
    root = ET.parse(path).getroot()
    base = root.find("bsdf/texture[@name='base_color']")
    assert base.get("type") == "bitmap"
    assert base.find("string[@name='filename']").get("value") == "m.albedo.exr"
    integrator = ET.SubElement(root, "integrator", type="aov")
    ET.SubElement(integrator, "string", name="aovs", value="a:albedo")
    root.append(ET.fromstring(
        f'<sensor type="orthographic"><transform name="to_world"><lookat origin="0,0,4" '
        f'target="0,0,0" up="0,1,0"/></transform><film type="hdrfilm"><integer name="width" '
        f'value="{SIZE}"/><integer name="height" value="{SIZE}"/><rfilter type="box"/><string '
        f'name="pixel_format" value="rgb"/></film><sampler type="independent"><integer '
        f'name="sample_count" value="256"/></sampler></sensor>'
    ))  # fmt: skip
    scene_path = tmp_path / "render.xml"
    scene_path.write_bytes(ET.tostring(root))
    img = np.array(mi.render(mi.load_file(str(scene_path)), seed=0), dtype=float)[..., :3]
    normals, expected = views[0][0], views[0][1]
    interior = normals[..., 2] >= 0.5
    assert np.max(np.abs(img - expected)[interior]) <= 0.0065


def test_gltf_carries_the_texture_as_base_colour(tmp_path, texture):
    import cv2
    import pygltflib
    import pygltflib.validator

    from rig.exporters.gltf import uv_sphere
    from rig.report.html import tonemap

    tex = AlbedoTexture(texture.values.astype(np.float32), texture.seen, "test pattern")
    path = write_material(LAMBERTIAN, "gltf", tmp_path / "m.glb", texture=tex)
    g = pygltflib.GLTF2().load(str(path))
    with pytest.warns(UserWarning, match="provisional"):  # pygltflib's own note
        pygltflib.validator.validate(g)
    pbr = g.materials[0].pbrMetallicRoughness
    assert pbr.baseColorFactor == [1.0, 1.0, 1.0, 1.0]
    image = g.images[g.textures[pbr.baseColorTexture.index].source]
    assert image.mimeType == "image/png"
    view = g.bufferViews[image.bufferView]
    png = g.binary_blob()[view.byteOffset : view.byteOffset + view.byteLength]
    assert png == texture_png(tex)
    bgra = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(bgra[..., 2::-1], tonemap(tex.albedo, exposure=1.0))
    np.testing.assert_array_equal(bgra[..., 3], np.where(texture.seen, 255, 0))
    # the mesh's texture coordinates are the texture's parametrisation of its vertices
    pos, uv, _ = uv_sphere()
    away = np.abs(pos[:, 1]) < 0.999  # not the poles (u undefined)
    got = direction_uv(pos[away].astype(float))
    du = np.abs(got[:, 0] - uv[away, 0])
    assert np.all(np.minimum(du, 1 - du) < 1e-6) and np.allclose(got[:, 1], uv[away, 1], atol=1e-6)


def test_without_maps_the_exports_are_unchanged(tmp_path, fixed_projection):
    plain = write_material(LAMBERTIAN, "mitsuba", tmp_path / "a.xml").read_bytes()
    assert b"texture" not in plain and b"to_world" not in plain
    assert not texture_file_for(tmp_path / "a.xml").exists()


@pytest.fixture(scope="module")
def spatial_session(tmp_path_factory):
    """A session folder with a spatially varying BRDF file (ACEScg maps at ANGLES, one material)
    and the calibration the export reads: normals per angle, camera.json and turntable.json
    whose axis (camera frame) is AXIS in the world frame."""
    from calibrate.camera import CameraModel
    from calibrate.io import camera_doc
    from capture.exr import write_exr
    from reconstruct.bases import make_basis
    from reconstruct.colourspace import convert_rgb
    from reconstruct.fit import FittedBRDF
    from rig.pipeline.spatial import save_spatial

    root = tmp_path_factory.mktemp("spatial") / "s1"
    calib = root / "calibration"
    calib.mkdir(parents=True)
    basis = make_basis("halfdiff", n_theta_h=4)
    coef = np.zeros((3, basis.n_functions))
    mean = FittedBRDF(basis, coef, {}, {}, colour_space="ACEScg")
    maps = {}
    for k, angle in enumerate(ANGLES):
        n, albedo = camera_view(angle)
        inside = np.linalg.norm(n, axis=-1) > 0.5
        albedo[inside] = convert_rgb(albedo[inside], "linear-sRGB", "ACEScg")
        if k == 0:  # a fitted albedo that is no reflectance, near the outline: left out
            albedo[SIZE - 1, SIZE // 2] = 5.0
        maps[angle] = (albedo, inside[..., None].astype(np.float32) * 0.5)
        write_exr(calib / ("normals.exr" if k == 0 else f"normals-a{angle:g}.exr"),
                  n.astype(np.float32))  # fmt: skip
    R = Rotation.from_euler("xyz", [170.0, 10.0, -5.0], degrees=True).as_matrix()
    camera = CameraModel(np.eye(3), np.zeros(5), (SIZE, SIZE), R=R, t=np.zeros(3))
    (calib / "camera.json").write_text(json.dumps(camera_doc(camera, pose_source="turntable")))
    (calib / "turntable.json").write_text(json.dumps({"axis_camera": (R @ AXIS).tolist(),
                                                       "scale": 1.0}))  # fmt: skip
    out = save_spatial(root / "reconstruct" / "brdf.npz", mean, [mean], maps, {})
    return out


def test_texture_of_a_spatial_brdf_file_is_its_maps_resampled_in_linear_srgb(
    spatial_session,
):
    """The file's ACEScg maps, read with the session's float32 normals and calibrated axis, give
    the texture of the linear-sRGB pattern within the interpolation bound (float32 normals flip
    the arbitrary diagonals of the pixel grid's Delaunay squares: not the same texture bit for
    bit); the one pixel of albedo 5 is left out (kept, it would break the bound)."""
    from rig.exporters.texture import spatial_albedo_texture

    got = spatial_albedo_texture(spatial_session, height=TEX_HEIGHT)
    bound, _, inner = interpolation_bound(got.seen)
    err = np.abs(got.albedo - pattern(texel_directions(TEX_HEIGHT, 2 * TEX_HEIGHT)))
    # + the ACEScg round trip of colour-science's rounded matrices (2e-5) and float32
    assert np.all(err[got.seen] <= bound[got.seen] + 1e-4) and np.all(got.seen[inner])
    assert "at 0, 120 deg (ACEScg -> linear-sRGB), axis from turntable.json" in got.source
    assert got.source.endswith("1 pixel(s) outside [0, 1] left out")


def test_cli_export_writes_the_texture_when_the_brdf_file_has_maps(
    tmp_path, spatial_session, monkeypatch, capsys
):
    """``rig brdf export`` hands the texture to the writer (the principled projection, seconds
    of renders tested in test_exporters.py, is stubbed: it is not what this test is about)."""
    from types import SimpleNamespace

    import pygltflib

    import rig.exporters.export as export
    from rig.cli import main
    from rig.exporters.texture import spatial_albedo_texture

    fit = SimpleNamespace(material=LAMBERTIAN, hemisphere_rel_rmse=0.0, colour_space="linear-sRGB")
    monkeypatch.setattr(export, "project_principled", lambda brdf: fit)
    monkeypatch.setattr(export, "environment_errors", lambda *a, **k: {})
    out = tmp_path / "m.glb"
    assert (
        main(["brdf", "export", str(spatial_session), "--format", "gltf", "--out", str(out)]) == 0
    )
    assert (
        "base_color written as a texture 512x256 (the value above is the pixel average): albedo maps of brdf.npz"
        in capsys.readouterr().out
    )
    g = pygltflib.GLTF2().load(str(out))
    view = g.bufferViews[g.images[0].bufferView]
    png = g.binary_blob()[view.byteOffset : view.byteOffset + view.byteLength]
    assert png == texture_png(spatial_albedo_texture(spatial_session))
