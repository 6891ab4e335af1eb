import pytest

from simscatter.config import SpecError, load_scene, read_scene_dict, spec_from_dict


def _raw(path):
    return read_scene_dict(path)


def test_shipped_scenes_load(quick_scene, default_scene):
    d = load_scene(default_scene)
    q = load_scene(quick_scene)
    assert (d.width_px, d.height_px) == (1224, 1024)  # one micro-polarizer channel of the 2448x2048 sensor
    assert d.camera.sensor_width_mm == pytest.approx(2448 * 3.45e-3)
    assert q.width_px * q.height_px < 5000
    assert d.medium.dose_levels_ml == [0, 10, 20, 30, 40, 50, 60]
    assert d.water_volume_ml == pytest.approx(0.4 * 0.3 * 0.3 * 1e6)  # the filled tank
    assert d.medium.stock == "intralipid20"


def test_unknown_key_is_named(quick_scene):
    raw = _raw(quick_scene)
    raw["tank"]["wall_thicknes_m"] = 0.01
    with pytest.raises(SpecError, match=r"scene\.tank: unknown key 'wall_thicknes_m'"):
        spec_from_dict(raw)
    raw = _raw(quick_scene)
    raw["extra"] = {}
    with pytest.raises(SpecError, match="unknown key 'extra'"):
        spec_from_dict(raw)


def test_out_of_range_names_key_and_range(quick_scene):
    raw = _raw(quick_scene)
    raw["tank"]["wall_thickness_m"] = -0.01
    with pytest.raises(SpecError, match=r"scene\.tank\.wall_thickness_m = -0\.01 is out of range; allowed \[0\.0005, 0\.1\]"):
        spec_from_dict(raw)


@pytest.mark.parametrize("section,key,value,msg", [
    ("render", "spp", 1.5, "must be an integer"),
    ("render", "sampler", "sobol", "choose one of"),
    ("object", "offset_m", [0, 0], "must have 3 entries"),
    ("camera", "focal_length_mm", "16", "must be a number"),
    ("medium", "dose_levels_ml", [10, 0], "must start at 0"),
])
def test_bad_values(section, key, value, msg, quick_scene):
    raw = _raw(quick_scene)
    raw[section][key] = value
    with pytest.raises(SpecError, match=msg):
        spec_from_dict(raw)


def test_missing_key(quick_scene):
    raw = _raw(quick_scene)
    del raw["camera"]["focal_length_mm"]
    with pytest.raises(SpecError, match=r"scene\.camera\.focal_length_mm is missing"):
        spec_from_dict(raw)


def test_overrides_are_validated(quick_spec):
    s = quick_spec.with_overrides({"render.spp": 4, "object.shape": "torus"})
    assert s.render.spp == 4 and s.object.shape == "torus" and quick_spec.render.spp == 16
    with pytest.raises(SpecError, match="out of range"):
        quick_spec.with_overrides({"render.spp": 0})


def test_base_scene_is_merged_table_by_table(tmp_path, default_scene):
    (tmp_path / "a.toml").write_text(default_scene.read_text())
    (tmp_path / "b.toml").write_text('base = "a.toml"\nname = "b"\n[render]\nspp = 3\n')
    b, a = load_scene(tmp_path / "b.toml"), load_scene(default_scene)
    assert b.name == "b" and b.render.spp == 3
    assert b.render.sampler == a.render.sampler and b.tank == a.tank  # untouched keys come from the base
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    with pytest.raises(SpecError, match="cycle"):
        load_scene(tmp_path / "b.toml")
    (tmp_path / "c.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(SpecError, match="not found"):
        load_scene(tmp_path / "c.toml")


def test_ceiling_light_must_be_above_the_tank(default_scene):
    spec = load_scene(default_scene)
    with pytest.raises(SpecError, match="ceiling_height_m = 0.1 must be above"):
        spec.with_overrides({"lighting.ceiling_height_m": 0.1})
    assert spec.with_overrides({"lighting.ceiling_height_m": 0.1, "lighting.ceiling_radiance": 0.0})


def test_shipped_scenes_by_name_from_anywhere(tmp_path, monkeypatch, cli, quick_scene, default_scene):
    """`--scene mus_polar3d` / `quick` / `quick.toml` work outside the clone; a user scene's `base`
    may name one too; a missing scene says how paths resolve and which scenes ship."""
    from simscatter.config import SpecError, load_scene
    monkeypatch.chdir(tmp_path)
    assert load_scene("mus_polar3d").name == load_scene(default_scene).name
    assert load_scene("quick.toml").render.spp == load_scene(quick_scene).render.spp
    (tmp_path / "mine.toml").write_text('base = "quick"\nname = "mine"\n[render]\nspp = 3\n')
    assert load_scene("mine.toml").render.spp == 3
    with pytest.raises(SpecError, match=r"relative to the current folder, or a shipped scene: mus_polar3d, quick"):
        load_scene("nope")
    r = cli(["medium", "--scene", "mus_polar3d", "--doses", "0,30"])
    assert r.exit_code == 0, r.output
