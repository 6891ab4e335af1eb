"""Seeded procedural objects (simscatter/procedural.py): closed, chunky, deterministic, catalogued."""
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage, stats

from simscatter import procedural as P
from simscatter.config import SpecError

SEEDS = range(10)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def objects():
    return {(g, s): P.generate(g, s) for g in P.GENERATORS for s in SEEDS}


def _digest(mesh) -> str:
    return hashlib.sha256(np.ascontiguousarray(mesh.vertices).tobytes()
                          + np.ascontiguousarray(mesh.faces).tobytes()).hexdigest()


def _winding(mesh, p) -> float:
    """Generalised winding number of point p (van Oosterom & Strackee solid angles): 1 inside, 0 outside."""
    a, b, c = (mesh.triangles - p).transpose(1, 0, 2)
    la, lb, lc = (np.linalg.norm(t, axis=1) for t in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + (a * b).sum(1) * lc + (b * c).sum(1) * la + (c * a).sum(1) * lb
    return float(np.arctan2(num, den).sum() / (2 * np.pi))


def _crop_fill(mesh, axis, n=64, frac=256 / 449) -> float:
    """Best object-pixel share of a square crop 256 px wide when the largest extent spans 449 px
    (0.11 m seen in a 1224 px frame 0.3 m across), for the orthographic silhouette along ``axis``."""
    uv = np.delete(np.vstack([mesh.vertices, mesh.triangles_center]), axis, axis=1) + 0.5
    ij = np.clip((uv * n).astype(int), 0, n - 1)
    mask = np.zeros((n, n), bool)
    mask[ij[:, 0], ij[:, 1]] = True
    mask |= ndimage.binary_closing(mask, border_value=0)
    return float(ndimage.uniform_filter(mask.astype(float), int(round(frac * n)), mode="constant").max())


@pytest.mark.parametrize("generator", P.GENERATORS)
def test_meshes_are_closed_outward_and_chunky(objects, generator):
    for seed in range(8):
        m = objects[generator, seed].mesh
        v = np.asarray(m.vertices)
        assert np.isfinite(v).all()
        assert m.is_watertight and m.is_winding_consistent and m.body_count == 1, (generator, seed)
        assert m.volume > 0
        assert 5_000 <= len(m.faces) <= P.MAX_FACES, (generator, seed, len(m.faces))
        lo, hi = v.min(axis=0), v.max(axis=0)
        np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-12)  # centred on its bounding box
        assert (hi - lo).max() == pytest.approx(1.0)
        assert (hi - lo).min() >= 0.3, (generator, seed, hi - lo)
        assert m.volume >= 0.1 * np.prod(hi - lo), (generator, seed)
        for axis in (0, 2):  # front and side silhouettes fill half a 256 px crop
            assert _crop_fill(m, axis) >= 0.5, (generator, seed, axis)
        normals = m.vertex_normals
        for i in np.linspace(0, len(v) - 1, 4).astype(int):  # faces point outwards
            assert _winding(m, v[i] - 2e-3 * normals[i]) == pytest.approx(1.0, abs=1e-6)
            assert _winding(m, v[i] + 2e-3 * normals[i]) == pytest.approx(0.0, abs=1e-6)


def test_same_seed_same_mesh_and_params(objects):
    for g in P.GENERATORS:
        again = P.generate(g, 3)
        assert np.array_equal(again.mesh.vertices, objects[g, 3].mesh.vertices)
        assert np.array_equal(again.mesh.faces, objects[g, 3].mesh.faces)
        assert again.params == objects[g, 3].params and again.seed == 3 and again.generator == g


def test_same_seed_same_mesh_in_a_fresh_process(objects):
    code = ("import hashlib, numpy as np; from simscatter import procedural as P\n"
            "for g in P.GENERATORS:\n"
            "    m = P.generate(g, 5).mesh\n"
            "    print(hashlib.sha256(np.ascontiguousarray(m.vertices).tobytes()"
            " + np.ascontiguousarray(m.faces).tobytes()).hexdigest())\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [_digest(objects[g, 5].mesh) for g in P.GENERATORS]


@pytest.mark.parametrize("generator", P.GENERATORS)
def test_different_seeds_different_meshes(objects, generator):
    assert len({_digest(objects[generator, s].mesh) for s in SEEDS}) == len(SEEDS)


def test_params_are_json_and_describe_the_shape(objects):
    amplitudes = []
    for (g, s), obj in objects.items():
        p = obj.params
        assert json.loads(json.dumps(p)) == p
        relief = p["relief"]
        assert relief["amplitude"] >= 0.0 and len(relief["directions"]) == 3 * len(relief["phases"])
        amplitudes.append(relief["amplitude"])
        ext = obj.mesh.extents
        if g == "revolution":
            assert p["family"] in P.FAMILIES and p["family"] == P.family(s)
            assert p["open"] or p["family"] in ("vase", "bottle")
            # +y is the axis: height over diameter (max radius 0.5; the handle lies in the xy plane),
            # the relief's peaks (a few amplitudes) add to both
            assert ext[1] / ext[2] == pytest.approx(p["height"], abs=0.015 + 8 * relief["amplitude"])
            if p["handle"] is None:
                assert ext[0] == pytest.approx(ext[2], rel=0.03)
        elif g == "sculpture":
            assert len(p["primitives"]) >= 3
            assert {q["type"] for q in p["primitives"]} <= {"ellipsoid", "capsule", "plinth"}
        else:
            assert all(0.25 <= p[e] <= 1.8 for e in ("e1", "e2"))
            if p["taper"] == 0.0 and p["twist"] == 0.0:
                r = p["radii"]
                assert ext[0] / ext[1] == pytest.approx(r[0] / r[1], rel=0.08)
                assert ext[2] / ext[1] == pytest.approx(r[2] / r[1], rel=0.08)
    assert min(amplitudes) == 0.0 and max(amplitudes) > 0.005  # smooth ones and ones with relief


def test_open_vessels_have_a_cavity_closed_ones_are_solid(objects):
    seen = set()
    for s in SEEDS:
        obj = objects["revolution", s]
        v = np.asarray(obj.mesh.vertices)
        ext = obj.mesh.extents
        axis_x = v[:, 0].min() + 0.5 * ext[2]  # the handle, if any, is on +x
        y = v[:, 1].min() + 0.75 * ext[1]
        seen.add(obj.params["open"])
        assert _winding(obj.mesh, np.array([axis_x, y, 0.0])) == pytest.approx(0.0 if obj.params["open"] else 1.0,
                                                                                abs=1e-6), s
    assert True in seen


def test_generate_refuses_bad_input():
    for gen, seed in [("nosuch", 1), ("sculpture", -1), ("sculpture", 2 ** 31), ("sculpture", 1.5),
                      ("sculpture", True)]:
        with pytest.raises(SpecError) as err:
            P.generate(gen, seed)
        assert "\n" not in str(err.value)


def test_shape_strings_round_trip():
    for g in P.GENERATORS:
        for s in (0, 7, 2 ** 31 - 1):
            assert P.shape_string(g, s) == f"procedural:{g}:{s}"
            assert P.parse_shape(P.shape_string(g, s)) == (g, s)
    assert P.parse_shape("vase") is None and P.parse_shape("meshes/bunny.ply") is None
    for bad in ("procedural:abc", "procedural:sculpture:-1", "procedural:nosuch:3", "procedural:",
                "procedural:sculpture:2147483648", "procedural:sculpture:3:4", "procedural:sculpture:x"):
        with pytest.raises(SpecError):
            P.parse_shape(bad)


def test_catalogue_is_deterministic_prefix_stable_and_named(monkeypatch):
    monkeypatch.setattr(P, "_mesh", lambda *a: pytest.fail("catalogue() must not mesh"))
    monkeypatch.setattr(P, "_grid", lambda *a: pytest.fail("catalogue() must not evaluate fields"))
    cat = P.catalogue(200, 11)
    assert cat == P.catalogue(200, 11) and cat != P.catalogue(200, 12)
    assert P.catalogue(5, 11)[:3] == P.catalogue(3, 11) == cat[:3]
    assert len({e.name for e in cat}) == len(cat)
    kinds = {"sculpture": "Figurine", "superquadric": "Superquadric"}
    for j, e in enumerate(cat):
        assert re.fullmatch(r"[A-Z][A-Za-z0-9]*", e.name) and e.name.startswith(f"Proc{j:04d}")
        kind = P.family(e.seed).capitalize() if e.generator == "revolution" else kinds[e.generator]
        assert e.name == f"Proc{j:04d}{kind}"
        assert e.shape == P.shape_string(e.generator, e.seed) and P.parse_shape(e.shape) == (e.generator, e.seed)
        assert e.material in P.MATERIAL_SHARES and 0 <= e.seed < 2 ** 31
    assert {e.name[8:] for e in cat} >= {"Figurine", "Superquadric", "Vase", "Bowl", "Bottle", "Cup"}


def test_catalogue_shares():
    cat = P.catalogue(2000, 4)
    names = list(P.MATERIAL_SHARES)
    counts = np.array([sum(e.material == m for e in cat) for m in names])
    expected = len(cat) * np.array([P.MATERIAL_SHARES[m] for m in names])
    assert stats.chisquare(counts, expected).pvalue > 0.001
    for m in names:  # generator conditional on the material
        gens = np.array([sum(e.generator == g for e in cat if e.material == m) for g in P.GENERATORS])
        assert stats.chisquare(gens, gens.sum() * np.array(P.GENERATOR_SHARES[m])).pvalue > 0.001


def test_catalogue_refuses_bad_input():
    for n, seed in [(0, 1), (-3, 1), (5, -1), (5, 2 ** 31), (2.0, 1)]:
        with pytest.raises(SpecError):
            P.catalogue(n, seed)
