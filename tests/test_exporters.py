"""`rig brdf export` formats read back by their own libraries; Mitsuba renders the export."""

import json

import numpy as np
import pytest

from reconstruct.bases import make_basis
from reconstruct.brdffile import save_brdf
from reconstruct.colourspace import convert_rgb
from reconstruct.fit import FittedBRDF
from reconstruct.principled import Principled
from reconstruct.render import render, render_sphere_normals
from rig.cli import main
from rig.errors import ConfigError
from rig.exporters import write_material

MATERIAL = Principled(
    base_color=(0.612345678, 0.25, 0.125),
    base_metalness=0.25,
    specular_weight=0.875,
    specular_color=(1.0, 0.9, 0.8),
    specular_roughness=0.3456789,
    specular_ior=1.456789,
    coat_weight=0.3,
    coat_roughness=0.15,
)
OPENPBR = {
    "base_weight": 1.0,
    "base_color": MATERIAL.base_color,
    "base_metalness": 0.25,
    "specular_weight": 0.875,
    "specular_color": (1.0, 0.9, 0.8),
    "specular_roughness": 0.3456789,
    "specular_ior": 1.456789,
    "coat_weight": 0.3,
    "coat_roughness": 0.15,
    "coat_ior": 1.5,
}
FLOAT32 = 1e-7  # values stored as float32 (MaterialX 9 digits, USD float inputs)


def test_materialx_validates_and_holds_the_openpbr_values(tmp_path):
    import MaterialX as mx

    from rig.exporters.mtlx import standard_library

    path = write_material(MATERIAL, "mtlx", tmp_path / "m.mtlx", name="brick")
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(path))
    doc.setDataLibrary(standard_library())
    ok, message = doc.validate()
    assert ok, message
    assert doc.getColorSpace() == "lin_rec709"
    shader = doc.getNode("brick_shader")
    assert shader.getCategory() == "open_pbr_surface"
    assert doc.getNode("brick").getCategory() == "surfacematerial"
    for key, want in OPENPBR.items():
        got = shader.getInputValue(key)
        got = tuple(got.asTuple()) if hasattr(got, "asTuple") else got
        np.testing.assert_allclose(got, want, rtol=FLOAT32, err_msg=key)


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_loads_with_the_material_on_a_sphere(tmp_path, suffix):
    import pygltflib

    path = write_material(MATERIAL, "gltf", tmp_path / f"m{suffix}")
    g = pygltflib.GLTF2().load(str(path))
    mat = g.materials[g.meshes[0].primitives[0].material]
    pbr = mat.pbrMetallicRoughness
    assert pbr.baseColorFactor == [*MATERIAL.base_color, 1.0]
    assert (pbr.metallicFactor, pbr.roughnessFactor) == (0.25, 0.3456789)
    assert mat.extensions == {
        "KHR_materials_ior": {"ior": 1.456789},
        "KHR_materials_specular": {"specularFactor": 0.875, "specularColorFactor": [1.0, 0.9, 0.8]},
        "KHR_materials_clearcoat": {"clearcoatFactor": 0.3, "clearcoatRoughnessFactor": 0.15},
    }
    assert set(g.extensionsUsed) == set(mat.extensions)
    # the mesh: unit-sphere positions whose normals are the positions, 32 x 64 UV sphere
    pos = g.accessors[0]
    data = g.binary_blob() if suffix == ".glb" else g.decode_data_uri(g.buffers[0].uri)
    view = g.bufferViews[pos.bufferView]
    xyz = np.frombuffer(data, np.float32, pos.count * 3, view.byteOffset).reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(xyz, axis=1), 1.0, rtol=1e-6)
    assert g.accessors[3].count == 3 * (2 * 32 * 64 - 2 * 64)
    # triangles wind counter-clockwise seen from outside (glTF's front faces)
    iv = g.bufferViews[g.accessors[3].bufferView]
    tri = np.frombuffer(data, np.uint16, g.accessors[3].count, iv.byteOffset).reshape(-1, 3)
    a, b, c = xyz[tri[:, 0]], xyz[tri[:, 1]], xyz[tri[:, 2]]
    assert np.all(np.sum(np.cross(b - a, c - a) * (a + b + c), axis=1) > 0)


def test_usd_stage_has_preview_surface_and_materialx_networks(tmp_path):
    from pxr import Usd, UsdShade

    path = write_material(MATERIAL, "usd", tmp_path / "m.usda")
    stage = Usd.Stage.Open(str(path))
    sphere = stage.GetPrimAtPath("/rig/sphere")
    mat, _ = UsdShade.MaterialBindingAPI(sphere).ComputeBoundMaterial()
    preview, _, _ = mat.ComputeSurfaceSource()
    assert preview.GetIdAttr().Get() == "UsdPreviewSurface"
    want = {
        "diffuseColor": MATERIAL.base_color,
        "metallic": 0.25,
        "roughness": 0.3456789,
        "ior": 1.456789,
        "clearcoat": 0.3,
        "clearcoatRoughness": 0.15,
    }
    for key, value in want.items():
        np.testing.assert_allclose(
            tuple(np.atleast_1d(preview.GetInput(key).Get())), value, rtol=FLOAT32, err_msg=key
        )
    assert preview.GetInput("useSpecularWorkflow").Get() == 0
    assert preview.GetInput("diffuseColor").GetAttr().GetColorSpace() == "lin_rec709"
    openpbr, _, _ = mat.ComputeSurfaceSource("mtlx")
    assert openpbr.GetIdAttr().Get() == "ND_open_pbr_surface_surfaceshader"
    for key, value in OPENPBR.items():
        np.testing.assert_allclose(
            tuple(np.atleast_1d(openpbr.GetInput(key).Get())), value, rtol=FLOAT32, err_msg=key
        )


def test_pbrt_snippet_text(tmp_path):
    path = write_material(MATERIAL, "pbrt", tmp_path / "m.pbrt", name="m")
    lines = path.read_text().splitlines()
    alpha = repr(0.3456789**2)
    assert lines[1:] == [
        'ColorSpace "srgb"',
        'MakeNamedMaterial "m_dielectric"',
        '    "string type" [ "coateddiffuse" ]',
        '    "rgb reflectance" [ 0.612345678 0.25 0.125 ]',
        f'    "float roughness" [ {alpha} ]',
        '    "float eta" [ 1.456789 ]',
        '    "bool remaproughness" false',
        'MakeNamedMaterial "m_metal"',
        '    "string type" [ "conductor" ]',
        '    "rgb reflectance" [ 0.612345678 0.25 0.125 ]',
        f'    "float roughness" [ {alpha} ]',
        '    "bool remaproughness" false',
        'MakeNamedMaterial "m"',
        '    "string type" [ "mix" ]',
        '    "string materials" [ "m_dielectric" "m_metal" ]',
        '    "float amount" [ 0.25 ]',
        "AttributeBegin",
        '    NamedMaterial "m"',
        '    Shape "sphere" "float radius" [ 1 ]',
        "AttributeEnd",
    ]
    # the measured route (issue 27): the BRDF itself as an RGL .bsdf beside the scene
    from rig.exporters.rgl import rgl_tables

    tables = rgl_tables(MATERIAL, 0.1, resolution=4, n_theta_i=3)
    path = write_material(
        MATERIAL, "pbrt", tmp_path / "r.pbrt", name="m", note="held: x", measured=tables
    )
    lines = path.read_text().splitlines()
    assert lines[1:6] == [
        "# held: x",
        'ColorSpace "srgb"',
        "# the measured route: the BRDF itself as an RGL tensor file (rig.exporters.rgl)",
        'MakeNamedMaterial "m_measured"',
        '    "string type" [ "measured" ]',
    ]
    assert lines[6] == '    "string filename" [ "r.bsdf" ]' and (tmp_path / "r.bsdf").is_file()
    lambert = write_material(
        Principled(base_color=0.5, specular_weight=0.0), "pbrt", tmp_path / "l.pbrt", name="l"
    )
    assert '    "string type" [ "diffuse" ]' in lambert.read_text().splitlines()


def test_bad_names_and_suffixes_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"format gltf writes \.gltf, \.glb"):
        write_material(MATERIAL, "gltf", tmp_path / "m.mtlx")
    with pytest.raises(ConfigError, match=r"material name '1 bad' is not allowed"):
        write_material(MATERIAL, "mtlx", tmp_path / "m.mtlx", name="1 bad")
    with pytest.raises(ConfigError, match=r"format 'merl' is not a principled format"):
        write_material(MATERIAL, "merl", tmp_path / "m.binary")


MITSUBA_TOL = 0.02  # the bound for the Mitsuba render of the exported XML
MITSUBA_FAMILIES = {
    "lambertian": Principled(base_color=(0.6, 0.5, 0.4), specular_weight=0.0),
    "ggx conductor": Principled(
        base_color=(0.95, 0.7, 0.4), base_metalness=1.0, specular_roughness=0.5
    ),
    "ggx plastic": Principled(base_color=(0.5, 0.2, 0.1), specular_roughness=0.4),
}


@pytest.mark.parametrize(
    "family",
    [pytest.param("lambertian", marks=pytest.mark.slow), "ggx conductor",
     pytest.param("ggx plastic", marks=pytest.mark.slow)],
)  # fmt: skip
def test_mitsuba_renders_the_exported_xml_like_rig_render(tmp_path, family):
    """The exported XML, loaded by Mitsuba, renders a sphere under a map ('sunset', not one of
    the export's fit environments) within 2% of `reconstruct.render` of the principled
    material. 2 seeds give the Monte Carlo noise of their mean."""
    from sim.environments import make_environment
    from sim.mitsuba import _mi, render_sphere_mitsuba

    mi = _mi()
    material = MITSUBA_FAMILIES[family]
    path = write_material(material, "mitsuba", tmp_path / "m.xml")
    shape = mi.load_file(str(path)).shapes()[0]
    env = make_environment("sunset", height=32, seed=0)
    size = 16
    # upsample: Mitsuba gets each texel replicated 4 x 4, the piecewise-constant map we integrate
    m0, _ = render_sphere_mitsuba(shape.bsdf(), env, size=size, spp=2048, seed=0, upsample=4)
    m1, _ = render_sphere_mitsuba(shape.bsdf(), env, size=size, spp=2048, seed=1, upsample=4)
    # Mitsuba's box filter averages each pixel's footprint: ours 4 x 4 supersampled, averaged
    # (at 16 px, centre samples alone were 3.4% off a conductor's highlight near the rim)
    fine = render(material, render_sphere_normals(4 * size), env)
    ours = fine.reshape(size, 4, size, 4, 3).mean(axis=(1, 3))
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    interior = np.hypot(x, y) < 1 - 2.0 / size
    mean, ref = 0.5 * (m0 + m1)[interior], ours[interior]
    err = np.linalg.norm(mean - ref) / np.linalg.norm(ref)
    noise = 0.5 * np.linalg.norm(m0[interior] - m1[interior]) / np.linalg.norm(ref)
    print(f"mitsuba vs rig render ({family}): {err:.4f}, noise {noise:.4f}")
    assert err < MITSUBA_TOL, (err, noise)
    # not vacuous: the Monte Carlo noise of the mean is well below the bound (it is ~1% here,
    # dominated by the sun, and hardly falls with more samples: 1.04% at 2048, 1.01% at 3072)
    assert noise < 0.6 * MITSUBA_TOL, noise


def test_mitsuba_model_is_mitsubas_principled():
    # the model the Mitsuba export is fitted in equals Mitsuba's own eval (float32 there)
    from reconstruct.principled import MitsubaPrincipled
    from sim.mitsuba import mitsuba_eval

    rng = np.random.default_rng(5)
    wi, wo = (rng.normal(size=(300, 3)) for _ in range(2))
    for v in (wi, wo):
        v[:, 2] = np.abs(v[:, 2]) + 0.05
        v /= np.linalg.norm(v, axis=1, keepdims=True)
    model = MitsubaPrincipled((0.6, 0.3, 0.2), 0.3, 0.5, 1.5, 0.7, 0.4)
    bsdf = {"type": "principled", "spec_tint": 0.0}
    for key, value in model.params().items():
        bsdf[key] = {"type": "rgb", "value": value} if isinstance(value, list) else value
    np.testing.assert_allclose(model.eval(wi, wo), mitsuba_eval(bsdf, wi, wo), rtol=1e-5)


def test_mitsuba_export_is_fitted_in_mitsubas_model(tmp_path):
    # a Lambertian: Burley's diffuse is not Lambertian for any roughness; the fit of Mitsuba's
    # parameters by their renders beats the direct mapping, and the snippet says how close
    from reconstruct.principled import environment_errors, mitsuba_start
    from rig.exporters.mitsuba import FIT_ENV_HEIGHT, FIT_ENVIRONMENTS, principled_params
    from sim.environments import make_environment

    lambert = Principled(base_color=(0.6, 0.5, 0.4), specular_weight=0.0, specular_roughness=0.96)
    params, err = principled_params(lambert)
    envs = {k: make_environment(k, height=FIT_ENV_HEIGHT, seed=0) for k in FIT_ENVIRONMENTS}
    direct = environment_errors(lambert, mitsuba_start(lambert), envs, size=24)
    assert min(direct.values()) > 0.05 and err < 0.01
    assert 0.3 < params["roughness"] < 0.5  # retro-reflection and Fresnel darkening balance
    text = write_material(lambert, "mitsuba", tmp_path / "l.xml").read_text()
    assert f"relative RMSE of sphere renders against it {err:.2%} (studio, overcast)" in text
    assert f'<float name="roughness" value="{params["roughness"]!r}" />' in text


def test_cli_exports_a_fitted_brdf_converting_its_colour_space(tmp_path, capsys):
    basis = make_basis("halfdiff", n_theta_h=4)
    albedo = np.array([0.5, 0.35, 0.2])  # ACEScg
    coef = np.zeros((3, basis.n_functions))
    coef[:, 0] = albedo
    src = save_brdf(tmp_path / "m.npz", FittedBRDF(basis, coef, colour_space="ACEScg"))
    out = tmp_path / "m.gltf"
    assert main(["brdf", "export", str(src), "--format", "gltf", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "principled projection error" in printed and "sunny" in printed and "sunset" in printed
    # a Lambertian: no specular lobe, weight 0 with the IOR and the coat held (issue 27)
    held = "held at canonical values: specular_weight 0, specular_ior 1.5, coat_weight 0"
    assert held in printed
    doc = json.loads(out.read_text())
    want = convert_rgb(albedo, "ACEScg", "linear-sRGB")
    np.testing.assert_allclose(
        doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"][:3], want, rtol=1e-3
    )
    assert held in doc["materials"][0]["extras"]["rig"]  # the file states it too
    # the RGL tensor file of the BRDF itself: rgb x D / (4 sigma) = rho cos(theta_o) = albedo / pi
    # cos(theta_o) at every vertex above the horizon, in linear sRGB
    bsdf = tmp_path / "m.bsdf"
    assert main(["brdf", "export", str(src), "--format", "rgl", "--out", str(bsdf)]) == 0
    from sim.mitsuba import _mi

    f = _mi().tensor_io.read(str(bsdf))
    t, n = 3, f["rgb"].shape[-1]
    th_i = float(f["theta_i"][t])
    u = np.linspace(0, 1, n)
    th_m, dphi = np.meshgrid(u**2 * np.pi / 2, (2 * u - 1) * np.pi)
    wi = np.array([np.sin(th_i), 0, np.cos(th_i)])
    m = np.stack([np.cos(dphi) * np.sin(th_m), np.sin(dphi) * np.sin(th_m), np.cos(th_m)], -1)
    wo_z = 2 * (m @ wi) * m[..., 2] - wi[2]
    value = f["rgb"][0, t] * f["ndf"][0][None, None, :] / (4 * f["sigma"][0, t])
    ok = (m @ wi > 0) & (wo_z > 1e-3)
    want_rho_cos = want[:, None] / np.pi * wo_z[ok][None, :]
    np.testing.assert_allclose(value[:, ok], want_rho_cos, rtol=1e-4, atol=1e-7)
    assert np.all(value[:, ~ok & (wo_z < 0)] == 0)
    assert main(["brdf", "export", str(src), "--format", "obj", "--out", str(out)]) == 1
    assert "format 'obj' is unknown; valid formats: mtlx, gltf, usd, mitsuba, pbrt, merl, rgl" in (
        capsys.readouterr().err
    )
