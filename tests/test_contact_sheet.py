"""render --sheet: the contact sheet PNG of a capture (simscatter/contact_sheet.py)."""
import numpy as np

from simscatter.contact_sheet import panels


def test_panels_are_the_angles_dop_and_aop_of_the_images():
    imgs = np.zeros((4, 5, 4), np.float32)
    imgs[..., 0], imgs[..., 1], imgs[..., 2], imgs[..., 3] = 0.6, 0.4, 0.2, 0.4   # S0 0.8, S1 0.4, S2 0
    names = [p[0] for p in panels(imgs)]
    assert names == ["I0", "I45", "I90", "I135", "DoP", "AoP [deg]"]
    dop, aop = panels(imgs)[4][1], panels(imgs)[5][1]
    np.testing.assert_allclose(dop, 0.5)            # sqrt(0.4^2 + 0^2) / 0.8
    np.testing.assert_allclose(aop, 0.0, atol=1e-9)  # S1 > 0, S2 = 0: horizontal


def test_render_writes_the_sheet_and_names_it(cli, quick_scene, tmp_path):
    import matplotlib.image as mpimg
    out = tmp_path / "o"
    r = cli(["render", "--scene", quick_scene, "--dose-ml", "30", "--width", "32", "--height", "27", "--spp", "4",
             "--sheet", "--out", out])
    assert r.exit_code == 0, r.output
    sheet = out / "Sphere_front_3_sheet.png"
    assert str(sheet) in r.output and "quality custom" in r.output
    img = mpimg.imread(sheet)
    assert img.ndim == 3 and img.shape[1] > 3 * img.shape[0] and img[..., :3].std() > 0.05
    r = cli(["render", "--scene", quick_scene, "--dose-ml", "30", "--width", "32", "--height", "27", "--spp", "4",
             "--out", tmp_path / "p"])
    assert r.exit_code == 0 and not list((tmp_path / "p").glob("*_sheet.png"))
