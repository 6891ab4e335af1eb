"""render.quality: the presets fill what a scene leaves out, keys the scene sets win and are named
in the sidecar, commands that must stay unbiased refuse a denoiser the scene asks for."""
import pytest

from simscatter.config import QUALITY_PRESETS, SpecError, load_scene, unbiased


def test_the_default_scene_takes_the_dataset_preset(default_scene):
    spec = load_scene(default_scene)
    assert spec.render.quality == "dataset"
    for key, value in QUALITY_PRESETS["dataset"].items():
        assert getattr(spec.render, key) == value
    assert spec.preset_overrides() == {}


@pytest.mark.parametrize("name", ["preview", "dataset", "reference"])
def test_every_preset_resolves_and_a_key_set_over_it_wins(name, default_scene):
    spec = load_scene(default_scene).with_overrides({"render.quality": name})
    for key, value in QUALITY_PRESETS[name].items():
        assert getattr(spec.render, key) == value, key
    over = load_scene(default_scene).with_overrides({"render.quality": name, "render.spp": 9})
    assert over.render.spp == 9 and over.preset_overrides() == {"render.spp": 9}
    # a second change of preset refills what the scene never set, and keeps what it did
    back = over.with_overrides({"render.quality": "reference"})
    assert back.render.spp == 9 and back.render.denoise == "off"
    assert back.with_overrides({"render.quality": "preview"}).render.width_px == QUALITY_PRESETS["preview"]["width_px"]


def test_reference_never_denoises_and_custom_sets_nothing(default_scene, quick_scene):
    assert QUALITY_PRESETS["reference"]["denoise"] == "off"
    quick = load_scene(quick_scene)     # quality = "custom": its own 16 spp, no denoiser
    assert (quick.render.quality, quick.render.spp, quick.render.denoise) == ("custom", 16, "off")
    assert quick.preset_overrides() == {}


def test_a_scene_file_key_over_the_preset_is_reported(scene_file, default_scene):
    spec = load_scene(scene_file('[render]\nquality = "dataset"\nspp = 4\n', base=default_scene))
    assert spec.render.spp == 4 and spec.preset_overrides() == {"render.spp": 4}
    with pytest.raises(SpecError, match="render.quality"):
        load_scene(scene_file('[render]\nquality = "best"\n', base=default_scene))


def test_unbiased_switches_an_inherited_preset_and_refuses_a_named_one(scene_file, default_scene):
    inherited = load_scene(default_scene)
    assert inherited.render.denoise != "off"        # the default preset denoises...
    ref = unbiased(inherited, "validate")           # ...so validate takes the reference preset
    assert (ref.render.quality, ref.render.denoise) == ("reference", "off")
    named = load_scene(scene_file('[render]\nquality = "dataset"\n', base=default_scene))
    with pytest.raises(SpecError, match="unbiased images only.*render.quality = 'dataset'"):
        unbiased(named, "validate")
    asked = load_scene(scene_file('[render]\nquality = "reference"\ndenoise = "oidn"\n', base=default_scene))
    with pytest.raises(SpecError, match="render.denoise = 'oidn'"):
        unbiased(asked, "validate")


def test_validate_refuses_a_denoised_preset_and_writes_nothing(cli, scene_file, default_scene, tmp_path):
    scene = scene_file('[render]\nquality = "dataset"\n', base=default_scene)
    out = tmp_path / "report"
    r = cli(["validate", "--scene", scene, "--out", out, "--quick"])
    assert r.exit_code == 2 and "unbiased images only" in r.output
    assert not out.exists()


def test_the_sidecar_names_the_preset_and_what_was_set_over_it(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    from simscatter.quality import describe
    mat = load_material(quick_spec.object.material)
    cap, _ = capture(quick_spec, mat, "front", 30.0, k=3, seed=5, with_clean=False)
    assert cap.metadata["quality"] == {"preset": "custom", "overridden": {}, "measured": None}
    assert "not measured" in describe(cap.metadata["quality"])
    # the dataset preset on the quick scene's 64 x 54 frame: the size is set over it, so no
    # measurement is claimed; its spp and denoiser do come from the preset
    spec = quick_spec.with_overrides({"render.quality": "dataset"})
    cap, _ = capture(spec, mat, "front", 30.0, k=3, seed=5, with_clean=False)
    q = cap.metadata["quality"]
    assert q["preset"] == "dataset" and q["overridden"] == {"render.width_px": 64, "render.height_px": 54}
    assert q["measured"] is None and cap.metadata["denoise"]["method"] == QUALITY_PRESETS["dataset"]["denoise"]
    assert cap.metadata["spp"] == QUALITY_PRESETS["dataset"]["spp"]
    assert "set over it" in describe(q)


def test_a_sweep_names_its_quality_in_the_readme_and_every_sidecar(cli, default_scene, tmp_path):
    import json
    out = tmp_path / "s"
    r = cli(["sweep", "--scene", default_scene, "--objects", "sphere", "--views", "front", "--doses", "0,30",
             "--width", "24", "--height", "20", "--spp", "4", "--out", out])
    assert r.exit_code == 0, r.output
    readme = (out / "README.md").read_text()
    mode = QUALITY_PRESETS["dataset"]["denoise_quality"]
    assert f"Render quality: 4 spp, denoiser oidn (four analyzer images, {mode}); quality dataset, with " in readme
    for p in (out / "MuS-Polar3D_Mat").glob("*.json"):
        q = json.loads(p.read_text())["quality"]
        assert q["preset"] == "dataset" and q["overridden"]["render.spp"] == 4 and q["measured"] is None
