"""--separate: the renderer's diffuse and specular parts add up to the full render, and reach the .mat."""
import numpy as np
import pytest
import scipy.io



@pytest.mark.slow
def test_parts_add_up_to_the_full_render(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    from simscatter.separation import separation_stokes
    spec = quick_spec.with_overrides({"render.width_px": 32, "render.height_px": 27, "render.spp": 64})
    mat = load_material(spec.object.material)
    cap, _ = capture(spec, mat, "front", 0.0, k=0, seed=9)
    st = separation_stokes(spec, mat, "front", 0.0, seed=9, spp=cap.metadata["spp"])
    m = cap.ground_truth.mask
    full = cap.stokes[..., 0][m].sum()
    parts = (st["diffuse"] + st["specular"] - st["absorber"])[..., 0][m].sum()
    assert parts == pytest.approx(full, rel=0.03)
    # resin in water: the diffuse part dominates; the specular one is small (relative index 1.14) but there
    obj = full - st["absorber"][..., 0][m].sum()
    assert st["diffuse"][..., 0][m].sum() - st["absorber"][..., 0][m].sum() > 0.8 * obj
    assert st["specular"][..., 0][m].sum() - st["absorber"][..., 0][m].sum() > 0.001 * obj


@pytest.mark.slow
def test_render_separate_writes_the_keys(variant, tmp_path, quick_scene, cli):
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--index", "1", "--width", "24",
             "--height", "20", "--spp", "4", "--separate", "--exr", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "MuS-Polar3D_EXR").iterdir()) == ["Sphere_front_0.exr", "Sphere_front_1.exr"]
    for name in ("Sphere_front_1", "Sphere_front_0"):
        m = scipy.io.loadmat(tmp_path / "MuS-Polar3D_Mat" / f"{name}.mat")
        for k in ("I_diffuse_render", "I_specular_render"):
            assert m[k].dtype == np.float32 and m[k].shape == m["images"].shape and np.isfinite(m[k]).all()
            assert 0 <= m[k].min() and m[k].max() <= 1
        assert m["I_diffuse_render"][m["mask"].astype(bool)].mean() > 0


def test_under_a_denoiser_the_separated_images_are_rendered_as_the_sample(variant, tmp_path, quick_scene, cli):
    """Under a denoising preset the three separation renders go through the sample's denoiser (its
    seed, spp, denoiser), as the truth maps do: the file's I_diffuse_render is that, bit for bit, and
    the sidecar says so."""
    import dataclasses
    import json

    from simscatter.camera import develop
    from simscatter.config import load_scene
    from simscatter.denoise import denoise_as
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    r = cli(["render", "--scene", str(quick_scene), "--quality", "preview", "--dose-ml", "30", "--seed", "5",
             "--separate", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    side = json.loads((tmp_path / "MuS-Polar3D_Mat" / "Sphere_front_3.json").read_text())
    spp = side["spp"]
    assert side["separation"]["rendered_as"] == {"seed": 5, "spp": spp, "denoise": "oidn four high",
                                                 "as": "the sample's own render: its seed, spp and denoiser"}
    m = scipy.io.loadmat(tmp_path / "MuS-Polar3D_Mat" / "Sphere_front_3.mat")
    spec = load_scene(quick_scene).with_overrides({"render.quality": "preview", "render.seed": 5})
    mat = load_material(spec.object.material)
    shot = Shot(spec, mat, "front", 30.0)
    renders = {}
    for name, material, albedo in (("diffuse", dataclasses.replace(mat, specular_weight=0.0), True),
                                   ("absorber", dataclasses.replace(mat, diffuse_albedo=0.0, specular_weight=0.0), False)):
        scene = shot.scene(material=material, albedo=albedo, spp=spp)
        renders[name] = denoise_as(shot.render(scene, 5, spp), spec.render)
    want, _ = develop(spec.with_overrides({"camera.noise": "off"}), renders["diffuse"] - renders["absorber"],
                      side["sensor"]["gain_per_radiance"], None)
    assert np.array_equal(m["I_diffuse_render"], want.astype(np.float32))
