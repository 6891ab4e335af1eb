"""Material presets (``materials/*.toml``) and their polarization-aware Mitsuba BSDFs.

A depolarizing BSDF in a polarized render would silently lose every polarization cue (the plugins
that do are listed in this module), so such a plugin is an error here, never a fallback.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ._paths import data_dir
from .config import SpecError, build_dataclass, read_toml, spec_field

#: Mitsuba 3.9.1 BSDFs that fully depolarize in polarized variants (they call ``depolarizer``).
DEPOLARIZING_BSDFS = frozenset({"diffuse", "plastic", "roughplastic", "principled", "principledthin",
                                "roughdielectric", "thindielectric", "blendbsdf_depolarizing"})
#: BSDFs that keep the full Mueller matrix.
POLARIZATION_AWARE_BSDFS = frozenset({"pplastic", "dielectric", "conductor", "roughconductor",
                                      "measured_polarized", "polarizer", "retarder", "null",
                                      "blendbsdf"})  # a linear mix of its children, which are checked too
MATERIAL_MODELS = ("pplastic",)


@dataclass(frozen=True)
class MaterialSpec:
    """A material class: its typical values, and in ``ranges`` the [lo, hi] of each value that a
    randomized dataset draws from (uniformly; see :meth:`sample`)."""
    name: str = spec_field()
    model: str = spec_field()
    ior: float = spec_field(1.0, 3.0)
    diffuse_albedo: float = spec_field(0.0, 1.0)
    roughness: float = spec_field(0.001, 1.0)  # GGX alpha
    specular_weight: float = spec_field(0.0, 1.0)
    ranges: dict = dataclasses.field(default_factory=dict, compare=False)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "MaterialSpec":
        """The inverse of :meth:`to_dict` (a sidecar's ``material``); unknown keys are ignored."""
        names = {f.name for f in dataclasses.fields(cls)} - {"ranges"}
        return cls(**{k: v for k, v in d.items() if k in names},
                   ranges={k: tuple(v) for k, v in d.get("ranges", {}).items()})

    def sample(self, rng) -> "MaterialSpec":
        """One member of the class: every ranged value drawn uniformly from its range (numpy rng)."""
        return dataclasses.replace(self, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in sorted(self.ranges.items())})


RANGED = ("ior", "diffuse_albedo", "roughness", "specular_weight")


def _ranges(ranges, where: str) -> dict:
    if not isinstance(ranges, dict):
        raise SpecError(f"{where}.ranges must be a table of [lo, hi] pairs")
    bounds = {f.name: f.metadata for f in dataclasses.fields(MaterialSpec)}
    out = {}
    for key, pair in ranges.items():
        if key not in RANGED:
            raise SpecError(f"{where}.ranges: unknown key '{key}' (allowed: {', '.join(RANGED)})")
        ok = isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair)
        lo, hi = (float(v) for v in pair) if ok else (None, None)
        meta = bounds[key]
        if not ok or not (meta["lo"] <= lo <= hi <= meta["hi"]):
            raise SpecError(f"{where}.ranges.{key} = {pair!r} must be [lo, hi] with "
                            f"{meta['lo']} <= lo <= hi <= {meta['hi']}")
        out[key] = (lo, hi)
    return out


def materials_dir() -> Path:
    return data_dir("materials")


def material_names() -> list[str]:
    return sorted(p.stem for p in materials_dir().glob("*.toml"))


def load_material(name_or_path: str) -> MaterialSpec:
    """A preset by name (``resin``) or a TOML file path."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        table = read_toml(p, "material file")
    else:
        f = materials_dir() / f"{name_or_path}.toml"
        if not f.is_file():
            raise SpecError(f"unknown material '{name_or_path}' (presets: {', '.join(material_names())})")
        table = read_toml(f, "material file")
    where = f"material {name_or_path}"
    table = dict(table)
    ranges = _ranges(table.pop("ranges", {}), where)
    spec = dataclasses.replace(build_dataclass(MaterialSpec, table, where), ranges=ranges)
    for key, (lo, hi) in ranges.items():
        if not lo <= getattr(spec, key) <= hi:
            raise SpecError(f"{where}: {key} = {getattr(spec, key)} lies outside its range [{lo}, {hi}]")
    check_polarization_aware(spec.model, f"material {spec.name}")
    if spec.model not in MATERIAL_MODELS:  # refused on loading, not when the first scene is built
        raise SpecError(f"material {spec.name}: model '{spec.model}' is not supported (use {', '.join(MATERIAL_MODELS)})")
    return spec


def check_polarization_aware(plugin: str, where: str) -> None:
    if plugin in DEPOLARIZING_BSDFS:
        raise SpecError(f"{where}: BSDF plugin '{plugin}' depolarizes light in Mitsuba's polarized variants; "
                        f"use one of {', '.join(sorted(POLARIZATION_AWARE_BSDFS))}")
    if plugin not in POLARIZATION_AWARE_BSDFS:
        raise SpecError(f"{where}: BSDF plugin '{plugin}' is not known to be polarization aware; "
                        f"use one of {', '.join(sorted(POLARIZATION_AWARE_BSDFS))}")


def check_scene_dict(d: dict, where: str = "scene") -> None:
    """Walk a Mitsuba scene dict and refuse any depolarizing BSDF, naming the plugin and its key."""
    for key, value in d.items():
        if isinstance(value, dict):
            t = value.get("type")
            if key == "bsdf" or (isinstance(t, str) and (t in DEPOLARIZING_BSDFS or t in POLARIZATION_AWARE_BSDFS)):
                check_polarization_aware(str(t), f"{where}.{key}")
            check_scene_dict(value, f"{where}.{key}")


def bsdf_dict(mat: MaterialSpec, exterior_ior: float) -> dict:
    """Mitsuba BSDF for ``mat`` immersed in a medium of index ``exterior_ior`` (water in the tank)."""
    if mat.model == "pplastic":
        return {
            "type": "pplastic",
            "diffuse_reflectance": {"type": "spectrum", "value": mat.diffuse_albedo},
            "specular_reflectance": {"type": "spectrum", "value": mat.specular_weight},
            "alpha": mat.roughness,
            "int_ior": mat.ior,
            "ext_ior": exterior_ior,
        }
    raise SpecError(f"material {mat.name}: model '{mat.model}' is not supported (use {', '.join(MATERIAL_MODELS)})")
