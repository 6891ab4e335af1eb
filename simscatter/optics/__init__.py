"""Optics of the turbid medium: water, Mie scattering, emulsion stocks, turbidity (numpy/scipy/miepython).

No Mitsuba here. Units everywhere: wavelength [nm], lengths [m], particle sizes [um], volumes [ml],
coefficients [1/m], angles [deg], turbidity [NTU].

Main entry points::

    from simscatter import optics
    stk = optics.stock("intralipid20")                      # or optics.load_stock("my.toml")
    mo = optics.medium_optics(stk, dose_ml=30, water_volume_ml=36000,
                              wavelength_nm=np.arange(400, 701, 10))
    mo.sigma_s_per_m, mo.sigma_a_per_m, mo.g, mo.s11, ...   # (n_wl,), (n_wl, n_angle)
    optics.ntu(stk, 30, 36000)                              # ISO 7027 nephelometer model
    optics.calibrate(stk, 36000, doses_ml, ntu_measured)    # fit concentration_scale, base_ntu
    optics.default_turbidity_curve()                        # the default rig's curve (a model)
"""
from .emulsion import (
    DEFAULT_ANGLE_DEG,
    STOCK_NAMES,
    CauchyIndex,
    Component,
    ConstantIndex,
    MediumOptics,
    MichelsFit,
    Stock,
    TableIndex,
    check_volumes,
    load_stock,
    medium_optics,
    stock,
    stock_fraction,
    stock_optics,
)
from .phase_table import DEFAULT_MU_NODES, PhaseTable
from .mie import LogNormal, Tabulated, phase_integral, polydisperse_mie, sphere_BohrenHuffman1983
from .turbidity import (
    DEFAULT_RIG_CONCENTRATION_SCALE,
    DEFAULT_RIG_STOCK,
    DEFAULT_RIG_WATER_VOLUME_ML,
    FORMAZIN_BETA90_PER_NTU,
    NEPHELOMETER_WAVELENGTH_NM,
    CalibrationResult,
    TurbidityCurve,
    beta90_per_m_sr,
    calibrate,
    default_turbidity_curve,
    load_ntu_csv,
    ntu,
)
from .water import (
    WATER_DATA_RANGE_NM,
    absorption_PopeFry1997_Segelstein1981,
    refractive_index_DaimonMasumura2007,
    water_absorption_per_m,
    water_refractive_index,
)

__all__ = [
    "DEFAULT_ANGLE_DEG", "STOCK_NAMES", "CauchyIndex", "Component", "ConstantIndex", "MediumOptics",
    "MichelsFit", "Stock", "TableIndex", "check_volumes", "load_stock", "medium_optics", "stock", "stock_fraction",
    "stock_optics", "LogNormal", "Tabulated", "phase_integral", "polydisperse_mie",
    "sphere_BohrenHuffman1983", "DEFAULT_MU_NODES", "PhaseTable", "DEFAULT_RIG_CONCENTRATION_SCALE", "DEFAULT_RIG_STOCK",
    "DEFAULT_RIG_WATER_VOLUME_ML", "FORMAZIN_BETA90_PER_NTU", "NEPHELOMETER_WAVELENGTH_NM",
    "CalibrationResult", "TurbidityCurve", "beta90_per_m_sr", "calibrate", "default_turbidity_curve",
    "load_ntu_csv", "ntu", "WATER_DATA_RANGE_NM", "absorption_PopeFry1997_Segelstein1981",
    "refractive_index_DaimonMasumura2007", "water_absorption_per_m", "water_refractive_index",
]
