"""What a sweep or a pretraining set renders: objects, jobs, seeds and the split by object.

A job is one (object, view): its clean (k = 0) capture and ground truth are rendered once and reused
for every dose. Jobs are plain, picklable data (they travel to process-pool and Dask workers), and a
job's identity never depends on which of its samples are already on disk, so any subset regenerates
the same bytes.

Seeds: ``derive_seed(global, object, view, k)`` = the first word of numpy's ``SeedSequence`` over
(global seed, the first two 32-bit words of sha256(object name), view index, k), masked to 31 bits.
Python's ``hash()`` is salted per process and is never used. With correlated sampling (the default)
every dose of an object-view renders with the k = 0 seed: the same paths are traced through a denser
medium, so the dose trend is smooth instead of carrying independent noise per dose. The sensor noise
stays per dose (capture seeds it from (seed, k)).
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..capture import object_name
from ..config import SceneSpec, SpecError, load_scene, read_scene_dict, scene_file
from ..materials import load_material, materials_dir
from ..shapes import BUILTIN_SHAPES, VIEWS
from ..writers.naming import dose_indices

SEED_DERIVATION = ("numpy SeedSequence([global_seed, sha256(object)[0:4] as uint32 LE, sha256(object)[4:8], "
                   "view index in (front, back, left, right, top), k]).generate_state(1)[0] & 0x7fffffff")
SPLITS = ("train", "val", "test")


def _name_words(name: str) -> list[int]:
    d = hashlib.sha256(name.encode("utf-8")).digest()
    return [int.from_bytes(d[0:4], "little"), int.from_bytes(d[4:8], "little")]


def derive_seed(global_seed: int, obj: str, view: str, k: int) -> int:
    """A render seed in [0, 2^31) from (global seed, object name, view, dose index)."""
    entropy = [int(global_seed)] + _name_words(obj) + [list(VIEWS).index(view), int(k)]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


def rng_for(global_seed: int, *words: str | int) -> np.random.Generator:
    """An independent numpy generator for a named purpose (split, pretraining sample i, ...)."""
    entropy = [int(global_seed)]
    for w in words:
        entropy += _name_words(w) if isinstance(w, str) else [int(w)]
    return np.random.default_rng(np.random.SeedSequence(entropy))


@dataclass(frozen=True)
class ObjectEntry:
    name: str               # dataset object name (CamelCase, no underscores)
    shape: str              # built-in shape name or absolute mesh path
    material: str           # preset name or absolute material TOML path
    split: str = ""         # "" = assigned from the seed and ratios


def _material(value: str, folder: Path | None, where: str) -> str:
    value = value.strip()
    if not value:
        raise SpecError(f"{where}: empty material")
    if value.endswith(".toml"):
        p = Path(value)
        if not p.is_absolute() and folder is not None:
            p = folder / p
        value = str(p.resolve())
    load_material(value)  # unknown names / bad files are bad input, before anything renders
    return value


def _procedural(item: str, global_seed: int) -> list[ObjectEntry]:
    """``procedural:N``: the first N objects of the seeded procedural catalogue (simscatter/procedural.py)."""
    from .. import procedural
    _, _, n_text = item.partition(":")
    try:
        n = int(n_text)
    except ValueError:
        n = 0
    if n < 1 or ":" in n_text:
        raise SpecError(f"--objects {item}: write procedural:N with a whole number N >= 1 of procedural objects")
    return [ObjectEntry(e.name, e.shape, _material(e.material, None, item)) for e in procedural.catalogue(n, global_seed)]


def parse_objects(text: str, default_material: str, global_seed: int = 0) -> list[ObjectEntry]:
    """``--objects``: a comma list of items, each a folder holding ``objects.csv`` (columns
    ``file,material[,name][,split]``, files relative to the folder), ``procedural:N`` (N seeded
    procedural objects of the dataset's kinds, their materials drawn in its proportions; from
    ``global_seed``), or ``shape[:material[:name]]`` (a built-in shape or a mesh path; material
    default: the scene's)."""
    entries = []
    for item in ([text] if Path(text).is_dir() else [x.strip() for x in text.split(",")]):
        if not item:
            continue
        if item.split(":")[0] == "procedural":
            entries += _procedural(item, global_seed)
        elif Path(item).is_dir():
            entries += _folder_objects(Path(item))
        else:
            entries += _shape_objects(item, default_material)
    if not entries:
        raise SpecError("--objects: no objects")
    seen = {}
    for e in entries:
        if e.name in seen:
            raise SpecError(f"--objects: two objects are named '{e.name}' ({seen[e.name]} and {e.shape}); "
                            "give them names")
        seen[e.name] = e.shape
    return entries


def _folder_objects(p: Path) -> list[ObjectEntry]:
    entries = []
    table = p / "objects.csv"
    if not table.is_file():
        raise SpecError(f"--objects {p}: folder has no objects.csv (columns file,material[,name][,split])")
    with open(table, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
        cols = set(rows[0].keys()) if rows else set()
    if not rows:
        raise SpecError(f"{table}: no rows")
    if not {"file", "material"} <= cols or cols - {"file", "material", "name", "split"}:
        raise SpecError(f"{table}: columns must be file,material[,name][,split]; got {','.join(sorted(cols))}")
    for i, row in enumerate(rows, start=2):
        where = f"{table} line {i}"
        file = (row.get("file") or "").strip()
        mesh = Path(file)
        mesh = mesh if mesh.is_absolute() else p / mesh
        if not file or not mesh.is_file():
            raise SpecError(f"{where}: mesh file not found: {mesh}")
        split = (row.get("split") or "").strip()
        if split and split not in SPLITS:
            raise SpecError(f"{where}: split '{split}' must be one of {', '.join(SPLITS)} or empty")
        entries.append(ObjectEntry(object_name((row.get("name") or "").strip() or mesh.stem),
                                   str(mesh.resolve()), _material(row["material"], p, where), split))
    return entries


def _shape_objects(item: str, default_material: str) -> list[ObjectEntry]:
    shape, _, rest = item.partition(":")
    material, _, label = rest.partition(":")
    if shape not in BUILTIN_SHAPES:
        mp = Path(shape)
        if not mp.suffix:
            raise SpecError(f"--objects: '{shape}' is neither a built-in shape "
                            f"({', '.join(BUILTIN_SHAPES)}), procedural:N, nor a folder or mesh file")
        if not mp.is_file():
            raise SpecError(f"--objects: mesh file not found: {mp}")
        shape = str(mp.resolve())
    return [ObjectEntry(object_name(label or Path(shape).stem), shape,
                        _material(material or default_material, Path.cwd(), "--objects"))]


def parse_ratios(text: str) -> tuple[float, float, float]:
    try:
        r = tuple(float(x) for x in text.replace(":", ",").split(","))
    except ValueError:
        r = ()
    if len(r) != 3 or not all(math.isfinite(x) and x >= 0 for x in r) or sum(r) <= 0:
        raise SpecError(f"--split = {text!r} must be three ratios train:val:test, e.g. 8:1:1")
    return r


def split_objects(names: list[str], ratios, global_seed: int, fixed: dict[str, str] | None = None) -> dict[str, str]:
    """{object: train|val|test}: objects with a fixed split keep it; the rest are shuffled with the
    seed and cut by the ratios (rounded; val and test first, so small sets stay in train)."""
    fixed = {k: v for k, v in (fixed or {}).items() if v}
    free = sorted(n for n in set(names) if n not in fixed)
    order = [free[i] for i in rng_for(global_seed, "split").permutation(len(free))]
    total = float(sum(ratios))
    n_val = int(round(len(free) * ratios[1] / total))
    n_test = min(int(round(len(free) * ratios[2] / total)), len(free) - n_val)
    out = dict(fixed)
    for i, n in enumerate(order):
        out[n] = "val" if i < n_val else "test" if i < n_val + n_test else "train"
    return out


def _mesh_files(p: Path) -> list[Path]:
    """A mesh file and, for an OBJ, the material libraries and texture maps it names."""
    files = [p]
    if p.suffix.lower() == ".obj":
        for lib in re.findall(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*$", p.read_bytes(), re.M):
            mtl = p.parent / lib.decode(errors="replace")
            if mtl.is_file():
                files.append(mtl)
                for tex in re.findall(rb"^[ \t]*map_\w+[ \t]+(?:.*[ \t])?(\S+)[ \t]*$", mtl.read_bytes(), re.M):
                    t = mtl.parent / tex.decode(errors="replace")
                    if t.is_file():
                        files.append(t)
    return files


def _generated(shape: str) -> bool:
    """A shape made by code (a built-in or a procedural object), not read from a file."""
    return shape in BUILTIN_SHAPES or shape.startswith("procedural:")


def _object_files(o: "ObjectEntry") -> list[Path]:
    """The input files of one object: its mesh (OBJ: with its .mtl and maps) and its material file."""
    files = [] if _generated(o.shape) else _mesh_files(Path(o.shape))
    m = Path(o.material)
    files.append(m if m.suffix == ".toml" else materials_dir() / f"{o.material}.toml")
    return files


def plan_inputs(scene_path: str, spec: SceneSpec, objects: list["ObjectEntry"]) -> dict[str, str]:
    """{file: sha256 of its contents} of every input file that shapes a sample: the scene and its
    ``base`` chain, the meshes (OBJ: with their .mtl and maps), the material files, the stock and
    turbidity-curve files and the camera's response CSV; and ``simscatter``: the package version
    (built-in shapes, stocks and presets are code)."""
    from ..medium import curve_path
    from ..camera import RESPONSE_DIR, response_names
    from .._atomic import file_sha256
    files = []
    read_scene_dict(scene_path, files=files)
    for o in objects:
        files += _object_files(o)
    base = Path(spec.source).parent if spec.source else Path.cwd()
    if spec.medium.stock.endswith(".toml"):
        files.append(base / spec.medium.stock)
    if curve_path(spec) is not None:
        files.append(curve_path(spec))
    resp = spec.camera.spectral_response
    if resp not in response_names():  # a built-in is code (or a CSV beside it), else a file
        files.append(base / resp)
    elif (RESPONSE_DIR / f"response_{resp}.csv").is_file():
        files.append(RESPONSE_DIR / f"response_{resp}.csv")
    out = {}
    for f in files:
        f = Path(f).resolve()
        if not f.is_file():
            raise SpecError(f"input file not found: {f}")
        out[str(f)] = file_sha256(f)
    return dict(sorted(out.items()), simscatter=__version__)


@dataclass(frozen=True)
class SampleJob:
    name: str
    k: int
    dose_ml: float
    seed: int


@dataclass(frozen=True)
class Job:
    """One (object, view): samples[0] is the clean (k = 0) capture, the rest are doses."""
    key: str                           # <Object>_<view>
    object: str
    view: str
    scene_path: str
    overrides: tuple                   # sorted (dotted key, value) pairs applied to the scene
    material: str
    material_params: tuple = ()        # sorted (key, value): a sampled member of the material class
    samples: tuple = ()
    extra: str = "{}"                  # JSON added to every sidecar under "sweep" (provenance)
    truth: bool = False                # also write the oracle's MuS-Polar3D_Truth/<name>.npz (k >= 1)
    exr: bool = False                  # also write MuS-Polar3D_EXR/<name>.exr (Stokes, depth, normals)
    separate: bool = False             # also render the diffuse/specular split (simscatter/separation.py)
    #: turbid doses rendered from one set of paths (capture.passes): 0 = all that share a phase
    #: matrix, 1 = each dose its own render
    doses_per_pass: int = 1
    #: (width, height) [px]: render a window of the frame placed around the object (simulate/crop.py),
    #: from the clean sample's seed; () = the whole frame
    crop: tuple = ()

    def spec(self) -> SceneSpec:
        return load_scene(self.scene_path).with_overrides(dict(self.overrides))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for key in ("exr", "separate"):  # absent when off: plans written before these options keep their fingerprint
            if not d[key]:
                del d[key]
        if d["doses_per_pass"] == 1:
            del d["doses_per_pass"]
        if not d["crop"]:
            del d["crop"]
        return d


@dataclass
class Plan:
    mode: str                          # "sweep" or "pretrain"
    jobs: list
    objects: list                      # ObjectEntry (base objects)
    splits: dict                       # sample object name -> split
    global_seed: int
    description: dict = field(default_factory=dict)  # what the dataset README and plan.json say
    inputs: dict = field(default_factory=dict)       # plan_inputs(): input file -> sha256 of its contents

    def samples(self) -> list[SampleJob]:
        return [s for j in self.jobs for s in j.samples]

    def fingerprint(self) -> str:
        """sha256 of everything that decides the output bytes (not the executor or thread count):
        the jobs (options, seeds, overrides) and the contents of every input file."""
        blob = json.dumps({"mode": self.mode, "jobs": [j.to_dict() for j in self.jobs], "splits": self.splits,
                           "seed": self.global_seed, "inputs": self.inputs}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()

    def job_fingerprints(self) -> dict[str, str]:
        """{job key: sha256 of the job and of the input files it reads} (the scene chain, stock, curve
        and response files, and its own object's mesh and material, not the other objects'): a
        finished sample may be kept by a rerun whose plan differs only in other jobs."""
        own = {o.name: {str(Path(f).resolve()) for f in _object_files(o)} for o in self.objects}
        others = set().union(*own.values()) if own else set()
        out = {}
        for j in self.jobs:
            base = json.loads(j.extra).get("base_object", j.object)
            files = {f: d for f, d in self.inputs.items() if f not in others or f in own.get(base, ())}
            blob = json.dumps({"mode": self.mode, "job": j.to_dict(), "seed": self.global_seed, "inputs": files},
                              sort_keys=True, default=str)
            out[j.key] = hashlib.sha256(blob.encode()).hexdigest()
        return out

    def job_of(self) -> dict[str, str]:
        """{sample name: its job's key}."""
        return {s.name: j.key for j in self.jobs for s in j.samples}


def _crop(spec: SceneSpec, crop) -> tuple:
    """The plan's crop size (width, height) checked against the frame, or () for whole frames."""
    if not crop:
        return ()
    from ..simulate.crop import check_size
    return tuple(check_size(spec, crop))


def _doses_ok(doses: list[float], spec: SceneSpec, what: str = "doses") -> None:
    if len(doses) < 2 or doses[0] != 0 or any(b <= a for a, b in zip(doses, doses[1:])):
        raise SpecError(f"{what} {doses} must start at 0 (k = 0 is clean water) and increase")
    if doses[-1] > spec.water_volume_ml:  # refused now, not after the clean capture has rendered
        raise SpecError(f"{what}: {doses[-1]:g} ml is more than the tank's water volume "
                        f"({spec.water_volume_ml:g} ml)")


def plan_sweep(scene_path: str, objects: list[ObjectEntry], *, views: list[str], base_overrides: dict,
               global_seed: int, ratios=(8, 1, 1), correlated: bool = True, truth: bool = False,
               exr: bool = False, separate: bool = False, doses_per_pass: int = 0, crop=None) -> Plan:
    """Every object x view x the scene's dose levels (after ``base_overrides``). ``doses_per_pass``:
    how many turbid doses of an object-view render from one set of paths (0: all of them).
    ``crop`` (width, height) [px]: each object-view renders a window of its frame placed around
    the object (:mod:`simscatter.simulate.crop`)."""
    if doses_per_pass < 0:
        raise SpecError(f"--doses-per-pass = {doses_per_pass} must be >= 0 (0: all doses in one pass, 1: one each)")
    spec = load_scene(scene_path).with_overrides(base_overrides)
    crop = _crop(spec, crop)
    doses = list(spec.medium.dose_levels_ml)
    _doses_ok(doses, spec)
    if not views:
        raise SpecError("--views: no views")
    for v in views:
        if v not in VIEWS:
            raise SpecError(f"--views: unknown view '{v}' (views: {', '.join(VIEWS)})")
    if len(set(views)) != len(views):
        raise SpecError(f"--views {','.join(views)}: each view once")
    jobs = []
    for obj in objects:
        for view in views:
            ovr = dict(base_overrides, **{"object.shape": obj.shape, "object.material": obj.material,
                                          # a procedural texture is the object's: one pattern for all its views
                                          "object.texture_seed": int(rng_for(global_seed, "texture", obj.name).integers(0, 2**31 - 1))})
            samples = tuple(SampleJob(f"{obj.name}_{view}_{k}", k, float(d),
                                      derive_seed(global_seed, obj.name, view, 0 if correlated else k))
                            for k, d in zip(dose_indices(doses), doses))
            extra = {"mode": "sweep", "global_seed": global_seed, "seed_derivation": SEED_DERIVATION,
                     "correlated_sampling": correlated,
                     "correlated_sampling_note": (
                         "every dose of this object-view renders with the same seed (that of k = 0): the "
                         "same random numbers through a denser medium, so the dose trend is smooth; sensor "
                         "noise is seeded per dose" if correlated else
                         "each dose renders with its own derived seed (independent noise per dose)"),
                     "clean_and_ground_truth": "rendered once per object-view and reused for every dose"}
            jobs.append(Job(f"{obj.name}_{view}", obj.name, view, str(scene_file(scene_path)),
                            tuple(sorted(ovr.items())), obj.material, (), samples,
                            json.dumps(extra, sort_keys=True), truth, exr, separate, doses_per_pass, crop))
    splits = split_objects([o.name for o in objects], ratios, global_seed, {o.name: o.split for o in objects})
    desc = {"scene": Path(scene_path).name, "overrides": base_overrides, "views": views, "doses_ml": doses,
            "doses_per_pass": doses_per_pass, **({"crop_size_px": list(crop)} if crop else {}),
            "objects": [dataclasses.asdict(o) for o in objects], "ratios": list(ratios),
            "correlated_sampling": correlated}
    return Plan("sweep", jobs, objects, splits, global_seed, desc, plan_inputs(scene_path, spec, objects))


#: Pretraining ranges. Multipliers scale the scene's own value; offsets are added to it [m].
PRETRAIN_RANGES = {
    "size_scale": (0.8, 1.2),
    "offset_m": (-0.02, 0.02),
    "radiance_scale": (0.6, 1.6),
    "ceiling_radiance_scale": (0.5, 1.5),
    "ceiling_height_m": (0.4, 0.9),
    "yaw_deg": (0.0, 360.0),
    "tilt_deg": (-15.0, 15.0),
}

#: texture classes and their shares of the real dataset (the paper's data analysis: 46/32/22 %)
PRETRAIN_TEXTURE_LEVELS = {"dull": 0.46, "balanced": 0.32, "rich": 0.22}


def draw_pretrain(rng: np.random.Generator, spec: SceneSpec, material, dose_range_ml,
                  dose_for_ntu=None) -> tuple[dict, dict, str, float]:
    """One pretraining sample's parameters from ``rng``: (scene overrides, material parameters,
    view, dose_ml). With ``dose_for_ntu`` (a function NTU -> dose), ``dose_range_ml`` is an NTU
    range: the turbidity is drawn uniformly and turned into its dose. The one place to add a
    parameter: draw new ones AFTER the existing draws, so the values already drawn for a seed stay
    the same."""
    r = PRETRAIN_RANGES
    mat = material.sample(rng)
    params = {k: getattr(mat, k) for k in sorted(material.ranges)}
    view = list(VIEWS)[int(rng.integers(len(VIEWS)))]
    dose = float(rng.uniform(*dose_range_ml))
    if dose_for_ntu is not None:
        dose = dose_for_ntu(dose)
    ovr = {
        "object.size_m": float(spec.object.size_m * rng.uniform(*r["size_scale"])),
        "object.offset_m": [float(spec.object.offset_m[i] + rng.uniform(*r["offset_m"])) for i in range(3)],
        "lighting.radiance": float(spec.lighting.radiance * rng.uniform(*r["radiance_scale"])),
        "lighting.ceiling_radiance": float(spec.lighting.ceiling_radiance * rng.uniform(*r["ceiling_radiance_scale"])),
        "lighting.ceiling_height_m": float(rng.uniform(*r["ceiling_height_m"])),
    }
    # procedural texture: one of the paper's three classes, in the real dataset's proportions
    levels, weights = zip(*PRETRAIN_TEXTURE_LEVELS.items())
    ovr["object.texture"] = levels[int(rng.choice(len(levels), p=np.asarray(weights) / sum(weights)))]
    ovr["object.texture_seed"] = int(rng.integers(0, 2**31 - 1))
    ovr["object.yaw_deg"] = float(rng.uniform(*r["yaw_deg"]))
    ovr["object.tilt_deg"] = float(rng.uniform(*r["tilt_deg"]))
    return ovr, params, view, dose


#: memory a planned and run pretraining sample holds in the coordinator (its job, its two sample
#: records, journal and manifest rows): 4.5 KB measured for the plan alone (count = 20000), x 2
BYTES_PER_PRETRAIN_SAMPLE = 9000


def _fits_in_memory(count: int) -> None:
    """Refuse a --count whose plan cannot be held here (the plan is built in memory, not streamed)."""
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - no sysconf
        return
    need = count * BYTES_PER_PRETRAIN_SAMPLE
    if need > 0.5 * avail:
        raise SpecError(f"--count = {count} needs about {need / 2**30:.1f} GiB to plan and track (about "
                        f"{BYTES_PER_PRETRAIN_SAMPLE // 1000} KB per sample), more than half of the "
                        f"{avail / 2**30:.1f} GiB free here; make several smaller sets with other --seed values")


def plan_pretrain(scene_path: str, objects: list[ObjectEntry], *, count: int, base_overrides: dict,
                  global_seed: int, dose_range_ml=(5.0, 60.0), ratios=(8, 1, 1), truth: bool = False,
                  ntu_range=None, doses_per_config: int = 1, crop=None) -> Plan:
    """``count`` randomized samples (each with its clean reference), objects taken in turn; sample i's
    parameters come from its own generator (seed, "pretrain", i), so any subset regenerates alike.
    ``ntu_range`` (lo, hi) draws the turbidity uniformly in NTU instead of the dose in ml.
    ``doses_per_config`` N > 1: count / N drawn configurations, each with N doses (drawn after its
    other parameters, named k = 1..N by increasing dose) rendered from one set of paths, as the
    real dataset holds every object at every dose."""
    if count < 1:
        raise SpecError(f"--count = {count} must be >= 1")
    if doses_per_config < 1 or count % doses_per_config:
        raise SpecError(f"--doses-per-config = {doses_per_config} must be >= 1 and divide --count = {count}")
    lo, hi = ntu_range or dose_range_ml
    what = "--ntu-range" if ntu_range else "--dose-range"
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise SpecError(f"{what} = {lo:g},{hi:g} must be 0 < lo <= hi")
    spec = load_scene(scene_path).with_overrides(base_overrides)
    crop = _crop(spec, crop)
    to_dose = None
    if not ntu_range:
        _doses_ok([0.0, hi], spec, what)
    if ntu_range:
        from ..medium import dose_for_ntu
        to_dose = functools.partial(dose_for_ntu, spec)
        to_dose(hi)  # out of reach: bad input now, not a failed sample later
    _fits_in_memory(count)
    width = max(5, len(str(count - 1)))
    jobs, splits_of = [], {}
    materials = {o.material: load_material(o.material) for o in objects}  # read once, not per sample
    base_split = split_objects([o.name for o in objects], ratios, global_seed, {o.name: o.split for o in objects})
    n_dose = doses_per_config
    for i in range(count // n_dose):
        obj = objects[i % len(objects)]
        rng = rng_for(global_seed, "pretrain", i)
        mspec = materials[obj.material]
        ovr, params, view, dose = draw_pretrain(rng, spec, mspec, (lo, hi), to_dose)
        doses = sorted({dose} | {float(to_dose(d) if to_dose else d) for d in rng.uniform(lo, hi, n_dose - 1)})
        if len(doses) != n_dose:   # pragma: no cover - equal draws from a continuous range
            raise SpecError(f"pretraining configuration {i} drew the same dose twice: use another --seed")
        name = object_name(f"{obj.name}{i:0{width}d}")
        seed = derive_seed(global_seed, name, view, 0)
        ovr_all = dict(base_overrides, **{"object.shape": obj.shape, "object.material": obj.material,
                                          "medium.dose_levels_ml": [0.0] + doses}, **ovr)
        samples = (SampleJob(f"{name}_{view}_0", 0, 0.0, seed),) + tuple(
            SampleJob(f"{name}_{view}_{k}", k, d, seed) for k, d in enumerate(doses, start=1))
        drawn = {"dose_ml": dose} if n_dose == 1 else {"doses_ml": doses}
        extra = {"mode": "pretrain", "index": i, "base_object": obj.name, "global_seed": global_seed,
                 "seed_derivation": f"{SEED_DERIVATION}; object = this sample's name ({name}), k = 0 for every capture",
                 "parameters_rng": "numpy default_rng(SeedSequence([global_seed, sha256('pretrain') words, i]))",
                 "sampled": {"view": view, **drawn, "scene_overrides": ovr, "material": params},
                 "ranges": {k: list(v) for k, v in PRETRAIN_RANGES.items()} | {("ntu" if ntu_range else "dose_ml"): [lo, hi]},
                 "correlated_sampling": True,
                 "clean_and_ground_truth": "the k = 0 capture, rendered once with the same seed and reused"}
        jobs.append(Job(f"{name}_{view}", name, view, str(scene_file(scene_path)),
                        tuple(sorted(ovr_all.items())), obj.material, tuple(sorted(params.items())),
                        samples, json.dumps(extra, sort_keys=True), truth, doses_per_pass=0 if n_dose > 1 else 1,
                        crop=crop))
        splits_of[name] = base_split[obj.name]
    desc = {"scene": Path(scene_path).name, "overrides": base_overrides, "count": count,
            **({"doses_per_config": n_dose} if n_dose > 1 else {}), **({"crop_size_px": list(crop)} if crop else {}),
            ("ntu_range" if ntu_range else "dose_range_ml"): [lo, hi], "ranges": {k: list(v) for k, v in PRETRAIN_RANGES.items()},
            "objects": [dataclasses.asdict(o) for o in objects], "ratios": list(ratios),
            "split_by": "base object"}
    return Plan("pretrain", jobs, objects, splits_of, global_seed, desc, plan_inputs(scene_path, spec, objects))
