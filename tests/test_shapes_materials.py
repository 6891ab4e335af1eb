import numpy as np
import pytest
import trimesh

from simscatter import shapes
from simscatter.config import SpecError
from simscatter.materials import check_scene_dict, load_material, material_names


@pytest.mark.parametrize("name", sorted(shapes.BUILTIN_SHAPES))
def test_builtin_shapes_normalise(name):
    m = shapes.normalise(shapes.builtin(name), 0.12)
    assert m.is_watertight and m.volume > 0  # outward normals
    assert m.extents.max() == pytest.approx(0.12)
    assert np.allclose(m.bounds.mean(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb"])
def test_mesh_files_any_unit_and_offset(tmp_path, ext):
    m = trimesh.creation.box(extents=[300.0, 150.0, 60.0])  # a scan in mm, far from the origin
    m.apply_translation([1000.0, -40.0, 7.0])
    p = tmp_path / f"scan.{ext}"
    m.export(p)
    loaded, label = shapes.resolve(str(p))
    n = shapes.normalise(loaded, 0.1)
    assert label == "scan"
    assert n.extents == pytest.approx([0.1, 0.05, 0.02], rel=1e-6)
    assert np.allclose(n.bounds.mean(axis=0), 0.0, atol=1e-9)


def test_bad_meshes(tmp_path):
    with pytest.raises(SpecError, match="not found"):
        shapes.resolve(str(tmp_path / "missing.obj"))
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\x01 not a mesh at all")
    with pytest.raises(SpecError, match="cannot read mesh|no triangles"):
        shapes.resolve(str(junk))
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(SpecError, match="cannot read mesh|no triangles"):
        shapes.resolve(str(empty))
    with pytest.raises(SpecError, match="unknown built-in shape"):
        shapes.resolve("dodecahedron")


def test_views_turn_the_named_side_to_the_camera():
    towards_camera = np.array([0.0, 0.0, 1.0])
    sides = {"front": [0, 0, 1], "back": [0, 0, -1], "left": [1, 0, 0], "right": [-1, 0, 0], "top": [0, 1, 0]}
    for view, side in sides.items():
        assert np.allclose(shapes.view_rotation(view) @ np.array(side, float), towards_camera, atol=1e-12), view


def test_material_presets():
    assert {"resin", "glazed_ceramic", "unglazed_ceramic"} <= set(material_names())
    g, r = load_material("glazed_ceramic"), load_material("resin")
    assert g.roughness < r.roughness and g.specular_weight > r.specular_weight
    with pytest.raises(SpecError, match="unknown material 'marble'"):
        load_material("marble")


def test_depolarizing_bsdf_is_an_error(tmp_path):
    p = tmp_path / "matte.toml"
    p.write_text('name = "matte"\nmodel = "diffuse"\nior = 1.5\ndiffuse_albedo = 0.5\nroughness = 0.5\nspecular_weight = 0\n')
    with pytest.raises(SpecError, match="'diffuse' depolarizes"):
        load_material(str(p))
    with pytest.raises(SpecError, match=r"scene\.wall\.bsdf: BSDF plugin 'roughplastic' depolarizes"):
        check_scene_dict({"wall": {"type": "rectangle", "bsdf": {"type": "roughplastic"}}})


def test_presets_have_ranges_and_sample_inside_them():
    import numpy as np
    from simscatter.materials import RANGED, load_material, material_names
    for name in material_names():
        m = load_material(name)
        assert set(m.ranges) == set(RANGED)
        a, b = (m.sample(np.random.default_rng(3)) for _ in range(2))
        assert a == b  # same seed, same member
        for key, (lo, hi) in m.ranges.items():
            assert lo <= getattr(a, key) <= hi
        draws = [m.sample(np.random.default_rng(s)).roughness for s in range(50)]
        assert max(draws) > min(draws)


def test_bad_ranges_are_refused(tmp_path):
    import pytest
    from simscatter.config import SpecError
    from simscatter.materials import load_material
    base = 'name = "x"\nmodel = "pplastic"\nior = 1.5\ndiffuse_albedo = 0.5\nroughness = 0.3\nspecular_weight = 0.5\n'
    for ranges, msg in (('[ranges]\nior = [1.6, 1.4]\n', "must be \\[lo, hi\\]"),
                        ('[ranges]\nshine = [0, 1]\n', "unknown key 'shine'"),
                        ('[ranges]\nroughness = [0.5, 0.9]\n', "outside its range")):
        (tmp_path / "x.toml").write_text(base + ranges)
        with pytest.raises(SpecError, match=msg):
            load_material(str(tmp_path / "x.toml"))


@pytest.mark.slow
def test_mesh_vertex_colours_become_the_albedo(tmp_path, variant, cli, scene_file):
    """A sphere coloured bright on its right half and dark on its left renders that way; with
    object.albedo = "material" the colours are ignored."""
    import json

    import numpy as np
    import scipy.io
    import trimesh
    from simscatter.shapes import vertex_albedo
    m = trimesh.creation.icosphere(4)
    right = m.vertices[:, 0] > 0
    m.visual.vertex_colors = np.where(right[:, None], [[230, 230, 230, 255]], [[40, 40, 40, 255]]).astype(np.uint8)
    m.export(tmp_path / "two_tone.ply")
    lin = vertex_albedo(trimesh.load(tmp_path / "two_tone.ply", force="mesh"))
    assert lin.max() == pytest.approx(((230 / 255 + 0.055) / 1.055) ** 2.4)   # sRGB decoded
    assert vertex_albedo(trimesh.creation.icosphere(2)) is None                # no colours: the material's
    ratios = {}
    for albedo in ("mesh", "material"):
        scene = scene_file(f'[object]\nshape = "two_tone.ply"\nalbedo = "{albedo}"\n', path=tmp_path / f"{albedo}.toml")
        out = tmp_path / albedo
        r = cli(["render", "--scene", str(scene), "--dose-ml", "0", "--spp", "16", "--out", str(out)])
        assert r.exit_code == 0, r.output
        mat = scipy.io.loadmat(out / "MuS-Polar3D_Mat" / "TwoTone_front_0.mat")
        img, mask = mat["images"].mean(-1), mat["mask"].astype(bool)
        half = np.arange(img.shape[1])[None, :] >= img.shape[1] / 2
        ratios[albedo] = img[mask & half].mean() / img[mask & ~half].mean()
        meta = json.loads((out / "MuS-Polar3D_Mat" / "TwoTone_front_0.json").read_text())
        assert meta["mesh"]["albedo"] == ("material" if albedo == "material" else "mesh colours (luminance of linear sRGB)")
    assert ratios["mesh"] > 2.0 and ratios["material"] == pytest.approx(1.0, abs=0.15)


def test_texture_coordinates_without_an_image_keep_the_material_albedo(tmp_path):
    """An OBJ with `vt` lines and no material: trimesh fills in a grey stand-in image (100/255),
    which must not become the object's albedo; a real texture image must."""
    import numpy as np
    import trimesh
    from PIL import Image
    from simscatter.shapes import load_mesh, vertex_albedo
    body = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
            "f 1/1 2/2 3/3\nf 1/1 2/2 4/4\nf 1/1 3/3 4/4\nf 2/2 3/3 4/4\n")
    (tmp_path / "bare.obj").write_text(body)
    bare = load_mesh(tmp_path / "bare.obj")
    assert bare.visual.kind == "texture"          # trimesh sees a textured mesh ...
    assert vertex_albedo(bare) is None            # ... but there is no texture: the material's albedo
    Image.fromarray(np.full((4, 4, 3), 230, np.uint8)).save(tmp_path / "white.png")
    (tmp_path / "tex.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd white.png\n")
    (tmp_path / "tex.obj").write_text("mtllib tex.mtl\nusemtl m\n" + body)
    lin = vertex_albedo(load_mesh(tmp_path / "tex.obj"))
    assert lin is not None and np.allclose(lin, ((230 / 255 + 0.055) / 1.055) ** 2.4, atol=1e-3)
    assert vertex_albedo(trimesh.creation.icosphere(1)) is None


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_ply_triangle_strips_are_triangulated(tmp_path, encoding):
    """A PLY whose faces are a `tristrips` element (-1 restarts a strip), as many public scans are:
    a 4 x 3 vertex grid in two strips, 12 triangles, all facing +z (the strips' winding kept)."""
    import numpy as np
    from simscatter.shapes import load_mesh
    nx, ny = 4, 3
    xs, ys = np.meshgrid(np.arange(nx, dtype=np.float32), np.arange(ny, dtype=np.float32))
    verts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(nx * ny, np.float32)])
    seq = []
    for r in range(ny - 1):
        if seq:
            seq.append(-1)
        for c in range(nx):
            seq += [(r + 1) * nx + c, r * nx + c]
    head = (f"ply\nformat {encoding} 1.0\nelement vertex {len(verts)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n")
    if encoding == "ascii":
        body = "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in verts) + f"{len(seq)} " + " ".join(map(str, seq)) + "\n"
        (tmp_path / "grid.ply").write_text(head + body)
    else:
        (tmp_path / "grid.ply").write_bytes(head.encode() + verts.astype("<f4").tobytes()
                                            + np.array([len(seq)] + seq, "<i4").tobytes())
    m = load_mesh(tmp_path / "grid.ply")
    assert len(m.faces) == 2 * (nx - 1) * (ny - 1)
    assert m.area == pytest.approx((nx - 1) * (ny - 1))
    assert np.allclose(m.face_normals, [0, 0, 1])


def test_object_pose_turns_the_object_before_the_view():
    from simscatter.shapes import object_rotation, rotation_matrix, view_rotation
    assert np.allclose(object_rotation("left"), view_rotation("left"))
    r = object_rotation("front", yaw_deg=90.0, tilt_deg=0.0)
    assert np.allclose(r @ [1, 0, 0], [0, 0, -1])  # the object's +x turned away from the camera
    assert np.allclose(object_rotation("top", 30.0, 10.0),
                       view_rotation("top") @ rotation_matrix("y", 30.0) @ rotation_matrix("x", 10.0))
