"""User stocks from TOML files (:func:`load_stock`; the format is in its docstring)."""
from __future__ import annotations

import tomllib
from pathlib import Path

from . import mie as _mie
from .index import CauchyIndex, ConstantIndex, TableIndex, finite
from .stocks import DEFAULT_N_QUAD, Component, MichelsFit, Stock


def _parse_distribution(d: dict, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: distribution must be a table")
    kind = d.get("kind")
    try:
        if kind == "lognormal":
            return _mie.LogNormal(float(d["median_diameter_um"]), float(d["geometric_sd"]),
                                  str(d.get("weighting", "volume")))
        if kind == "frisvad":
            return _mie.LogNormal.from_frisvad(float(d["r_vs_um"]), float(d["c_s"]))
        if kind == "tabulated":
            return _mie.Tabulated(tuple(d["diameter_um"]), tuple(d["weight"]), str(d.get("weighting", "number")))
    except KeyError as exc:
        raise ValueError(f"{where}: distribution kind {kind!r} needs key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    raise ValueError(f"{where}: distribution kind = {kind!r}, expected 'lognormal', 'frisvad' or 'tabulated'")


def _parse_index(d: dict, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: index must be a table")
    model = d.get("model")
    try:
        if model == "constant":
            return ConstantIndex(float(d["n"]), float(d.get("k", 0.0)))
        if model == "cauchy":
            return CauchyIndex(float(d["A"]), float(d.get("B_nm2", 0.0)), float(d.get("C_nm4", 0.0)),
                               float(d.get("k", 0.0)))
        if model == "table":
            return TableIndex(tuple(d["wavelength_nm"]), tuple(d["n"]), tuple(d.get("k", ())))
    except KeyError as exc:
        raise ValueError(f"{where}: index model {model!r} needs key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    raise ValueError(f"{where}: index model = {model!r}, expected 'constant', 'cauchy' or 'table'")


def load_stock(path) -> Stock:
    """Read a user stock from a TOML file. Raises ValueError naming the file and the bad key.

    Format (all lengths in um, wavelengths in nm)::

        name = "my_emulsion"
        description = "..."            # optional
        citation = "..."               # optional
        host_index_offset = 0.0        # host index minus water's (Daimon & Masumura 2007)
        n_quad = 48                    # optional log-normal quadrature nodes

        [[component]]
        name = "oil"
        volume_fraction = 0.2          # in the undiluted stock
        distribution = { kind = "lognormal", median_diameter_um = 0.27, geometric_sd = 1.55, weighting = "volume" }
        #   or { kind = "frisvad", r_vs_um = 0.475, c_s = 0.285 }
        #   or { kind = "tabulated", diameter_um = [0.1, 0.2], weight = [3, 1], weighting = "number" }
        index = { model = "cauchy", A = 1.4569, B_nm2 = 5760.0, k = 0.0 }
        #   or { model = "constant", n = 1.503 } or { model = "table", wavelength_nm = [...], n = [...], k = [...] }

        [fit]                           # optional: Michels-style mu_s = a lambda^-b [mm^-1], g = y0 - s lambda
        a = 3.873e8
        b = 2.397
        y0 = 1.090
        s = 6.812e-4
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"stock file {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"stock file {p}: not valid TOML ({exc})") from None
    known = {"name", "description", "citation", "host_index_offset", "n_quad", "component", "fit"}
    unknown = set(doc) - known
    if unknown:
        raise ValueError(f"stock file {p}: unknown keys {sorted(unknown)}; allowed {sorted(known)}")
    if "name" not in doc:
        raise ValueError(f"stock file {p}: missing 'name'")
    comps_raw = doc.get("component")
    if not isinstance(comps_raw, list) or not comps_raw:
        raise ValueError(f"stock file {p}: needs at least one [[component]] table")
    comps = []
    for i, c in enumerate(comps_raw):
        where = f"stock file {p}, component #{i + 1}"
        for key in ("volume_fraction", "distribution", "index"):
            if key not in c:
                raise ValueError(f"{where}: missing {key!r}")
        comps.append(Component(str(c.get("name", f"component{i + 1}")),
                               finite(f"{where}: volume_fraction", c["volume_fraction"], 0.0, 0.74),
                               _parse_distribution(c["distribution"], where), _parse_index(c["index"], where)))
    fit = None
    if "fit" in doc:
        f = doc["fit"]
        try:
            fit = MichelsFit(a=finite("fit.a", f["a"], 0.0), b=finite("fit.b", f["b"], 0.0, 8.0),
                             y0=finite("fit.y0", f["y0"], -1.0, 2.0), s=finite("fit.s", f["s"], -0.01, 0.01),
                             citation=str(f.get("citation", doc.get("citation", ""))))
        except KeyError as exc:
            raise ValueError(f"stock file {p}: [fit] needs key {exc.args[0]!r} (a, b, y0, s)") from None
    try:
        return Stock(name=str(doc["name"]), components=tuple(comps),
                     host_index_offset=doc.get("host_index_offset", 0.0), fit=fit,
                     description=str(doc.get("description", "")), citation=str(doc.get("citation", "")),
                     n_quad=int(doc.get("n_quad", DEFAULT_N_QUAD)))
    except ValueError as exc:
        raise ValueError(f"stock file {p}: {exc}") from None
