"""Pure-water tables: Pope & Fry (1997), Segelstein (1981), Daimon & Masumura (2007)."""
import numpy as np
import pytest

from simscatter.optics import water


def test_pope_fry_rows_reproduced():
    # table rows of Pope & Fry 1997 [1/m]
    a = water.absorption_PopeFry1997_Segelstein1981([400.0, 450.0, 550.0, 650.0, 700.0])
    np.testing.assert_allclose(a, [0.00663, 0.00922, 0.0565, 0.340, 0.624], rtol=1e-12)


def test_nir_matches_hale_querry_1973():
    # Hale & Querry 1973: k(850 nm) = 2.93e-7 -> a = 4 pi k / lambda = 4.33 1/m; k(800) = 1.25e-7 -> 1.96
    for lam, k in ((850.0, 2.93e-7), (800.0, 1.25e-7), (900.0, 4.86e-7)):
        a_hq = 4 * np.pi * k / (lam * 1e-9)
        assert water.water_absorption_per_m(lam)[0] == pytest.approx(a_hq, rel=0.03)


def test_table_covers_nephelometer_and_is_positive():
    wl = np.linspace(380.0, 900.0, 521)
    a = water.water_absorption_per_m(wl)
    assert np.all(np.isfinite(a)) and np.all(a > 0)
    assert water.water_absorption_per_m(860.0)[0] == pytest.approx(4.9, rel=0.05)


def test_refractive_index_reference_values():
    n = water.refractive_index_DaimonMasumura2007([450.0, 550.0, 589.3, 650.0])
    # Daimon & Masumura 2007 as tabulated on refractiveindex.info: 1.3396 / 1.3347 / 1.3334 / 1.3317
    np.testing.assert_allclose(n, [1.3396, 1.3347, 1.3334, 1.3317], atol=5e-4)


@pytest.mark.parametrize("bad", [379.0, 901.0, np.nan, np.inf, [500.0, 1200.0]])
def test_wavelength_out_of_range_raises(bad):
    with pytest.raises(ValueError, match="wavelength_nm"):
        water.water_absorption_per_m(bad)
    with pytest.raises(ValueError, match="wavelength_nm"):
        water.water_refractive_index(bad)
