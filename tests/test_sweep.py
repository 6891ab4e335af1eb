"""Sweeps: layout, split lists, seeds, reuse of the clean capture, resume after kill -9, locking,
broken meshes, and the same bytes from a process pool and a two-worker Dask LocalCluster."""
import csv
import fcntl
import functools
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from simscatter.config import SpecError
from simscatter.sweep import plan as P

TINY = ["--width", "24", "--height", "20", "--spp", "4"]
SWEEP_ARGS = ["--objects", "sphere,vase:glazed_ceramic", "--views", "front,left",
              "--doses", "0,30,60", "--seed", "11"] + TINY
NAMES = [f"{o}_{v}_{k}" for o in ("Sphere", "Vase") for v in ("front", "left") for k in (0, 3, 6)]


def tree(d: Path) -> dict:
    """sha256 of every file except the run's state folder and timings (seconds differ per run)."""
    out = {}
    for p in sorted(d.rglob("*")):
        rel = p.relative_to(d).as_posix()
        if p.is_file() and not rel.startswith(".simscatter/") and rel != "timings.csv":
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="session")
def sweep_cmd(quick_scene):
    """The tiny sweep's command line, without --out."""
    return ["sweep", "--scene", str(quick_scene)] + SWEEP_ARGS


@pytest.fixture(scope="session")
def run_sweep(sweep_cmd, cli):
    """``run_sweep(out, *extra)``: the tiny sweep into ``out``."""
    return lambda out, *extra: cli(sweep_cmd + ["--out", str(out), *extra])


@pytest.fixture(scope="module")
def reference(tmp_path_factory, variant, run_sweep):
    out = tmp_path_factory.mktemp("sweep") / "ref"
    r = run_sweep(out)
    assert r.exit_code == 0, r.output
    return out


# ---- plan ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_seed_is_derived_stably():
    s = P.derive_seed(11, "Sphere", "left", 2)
    h = hashlib.sha256(b"Sphere").digest()
    words = [11, int.from_bytes(h[:4], "little"), int.from_bytes(h[4:8], "little"), 2, 2]
    assert s == int(np.random.SeedSequence(words).generate_state(1, np.uint32)[0] & 0x7FFFFFFF)
    # and in a fresh interpreter with another hash salt (Python's hash() must play no part)
    code = "from simscatter.sweep.plan import derive_seed; print(derive_seed(11, 'Sphere', 'left', 2))"
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONHASHSEED": "123"}).stdout.strip()
    assert int(got) == s
    assert len({P.derive_seed(11, o, v, k) for o in ("A", "B") for v in ("front", "top") for k in (0, 1)}) == 8


def test_correlated_doses_share_the_render_seed(quick_scene):
    objs = P.parse_objects("sphere", "resin")
    corr = P.plan_sweep(str(quick_scene), objs, views=["front"], base_overrides={}, global_seed=3)
    ind = P.plan_sweep(str(quick_scene), objs, views=["front"], base_overrides={}, global_seed=3, correlated=False)
    assert len({s.seed for s in corr.jobs[0].samples}) == 1
    assert len({s.seed for s in ind.jobs[0].samples}) == len(ind.jobs[0].samples)
    assert corr.jobs[0].samples[0].seed == ind.jobs[0].samples[0].seed
    assert corr.fingerprint() != ind.fingerprint()


def test_split_by_object_is_deterministic():
    names = [f"Obj{i}" for i in range(20)]
    a = P.split_objects(names, (8, 1, 1), 5)
    assert a == P.split_objects(list(reversed(names)), (8, 1, 1), 5)
    assert sorted(a.values()).count("val") == 2 and sorted(a.values()).count("test") == 2
    assert a != P.split_objects(names, (8, 1, 1), 6)
    fixed = P.split_objects(names, (8, 1, 1), 5, {"Obj0": "test"})
    assert fixed["Obj0"] == "test"
    assert P.split_objects(["A", "B"], (8, 1, 1), 5) == {"A": "train", "B": "train"}


def test_objects_folder_table(tmp_path):
    import trimesh
    trimesh.creation.box().export(tmp_path / "box.ply")
    (tmp_path / "objects.csv").write_text("file,material,name,split\nbox.ply,unglazed_ceramic,my box,test\n")
    (e,) = P.parse_objects(str(tmp_path), "resin")
    assert e.name == "MyBox" and e.shape == str((tmp_path / "box.ply").resolve()) and e.split == "test"
    (tmp_path / "objects.csv").write_text("mesh,material\nbox.ply,resin\n")
    with pytest.raises(P.SpecError, match="columns must be file,material"):
        P.parse_objects(str(tmp_path), "resin")


def test_pretrain_subset_regenerates_the_same_jobs(quick_scene):
    objs = P.parse_objects("sphere,torus:unglazed_ceramic", "resin")
    a = P.plan_pretrain(str(quick_scene), objs, count=3, base_overrides={}, global_seed=2)
    b = P.plan_pretrain(str(quick_scene), objs, count=2, base_overrides={}, global_seed=2)
    assert a.jobs[:2] == b.jobs
    ex = [json.loads(j.extra)["sampled"] for j in a.jobs]
    assert len({e["dose_ml"] for e in ex}) == 3 and all(5 <= e["dose_ml"] <= 60 for e in ex)
    assert dict(a.jobs[1].material_params).keys() == {"diffuse_albedo", "ior", "roughness", "specular_weight"}
    many = P.plan_pretrain(str(quick_scene), objs, count=200, base_overrides={}, global_seed=2)
    levels = [json.loads(j.extra)["sampled"]["scene_overrides"]["object.texture"] for j in many.jobs]
    share = {lv: levels.count(lv) / len(levels) for lv in P.PRETRAIN_TEXTURE_LEVELS}
    for lv, p in P.PRETRAIN_TEXTURE_LEVELS.items():  # the real dataset's shares, within 3.5 sigma
        assert abs(share[lv] - p) < 3.5 * (p * (1 - p) / len(levels)) ** 0.5, share
    seeds = {json.loads(j.extra)["sampled"]["scene_overrides"]["object.texture_seed"] for j in many.jobs}
    assert len(seeds) == 200  # every pretraining object gets its own pattern


def test_sweep_gives_each_object_one_texture_pattern(quick_scene):
    objs = P.parse_objects("sphere,torus", "resin")
    plan = P.plan_sweep(str(quick_scene), objs, views=["front", "left"], base_overrides={}, global_seed=5)
    seed_of = {}
    for j in plan.jobs:
        seed_of.setdefault(j.object, set()).add(dict(j.overrides)["object.texture_seed"])
    assert all(len(v) == 1 for v in seed_of.values()) and len(set.union(*seed_of.values())) == 2


# ---- reuse of the clean capture ----------------------------------------------------------------

@pytest.mark.slow
def test_reference_reuse_gives_the_same_bytes(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    from simscatter.writers.mus_polar3d import mat_bytes, sidecar_bytes
    spec = quick_spec.with_overrides({"render.width_px": 24, "render.height_px": 20, "render.spp": 4})
    mat = load_material("resin")
    full, clean = capture(spec, mat, "front", 30.0, k=3, seed=4)
    ref, none = capture(spec, mat, "front", 0.0, k=0, seed=4)
    assert none is None
    reused, again = capture(spec, mat, "front", 30.0, k=3, seed=4, clean=ref)
    assert again is None and reused.timings_s["clean_render"] < 1e-3
    assert mat_bytes(reused) == mat_bytes(full) and sidecar_bytes(reused) == sidecar_bytes(full)
    assert mat_bytes(ref) == mat_bytes(clean)
    with pytest.raises(ValueError, match="clean"):
        capture(spec, mat, "left", 30.0, k=3, seed=4, clean=ref)


# ---- the sweep ---------------------------------------------------------------------------------

def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.mark.slow
def test_layout_csvs_and_keys(reference):
    d = reference
    for name in NAMES:
        assert sorted(p.name for p in (d / "MuS-Polar3D_Pol" / name).iterdir()) == \
            ["0.png", "135.png", "45.png", "90.png", "Normal_gt.png", "mask.png"]
        m = scipy.io.loadmat(d / "MuS-Polar3D_Mat" / f"{name}.mat")
        for key, shape in (("images", (20, 24, 4)), ("CleanWater", (20, 24, 4)), ("I_Normal_gt", (20, 24, 3)),
                           ("mask", (20, 24)), ("P", (20, 24, 5)), ("enhanced_images", (20, 24, 4)),
                           ("AoLP", (20, 24)), ("DoLP", (20, 24)), ("depth", (20, 24))):
            assert m[key].shape == shape, (name, key)
            assert m[key].dtype.kind != "f" or np.isfinite(m[key]).all()
    assert sorted(p.name for p in (d / "MuS-Polar3D_3D").iterdir()) == ["Sphere.obj", "Vase.obj"]
    assert (d / "MuS-Polar3D_3D" / "Vase.obj").read_text().count("\nf ") > 100
    rows = {k: _rows(d / f"{k}_list_withoutcleanwater.csv") for k in ("all", "train", "val", "test")}
    assert all(r[0] == ["name"] for r in rows.values())
    assert [r[0] for r in rows["all"][1:]] == sorted(f"{n}.mat" for n in NAMES if not n.endswith("_0"))
    assert sum(len(r) - 1 for k, r in rows.items() if k != "all") == 8  # every k >= 1 sample in one split
    man = _rows(d / "manifest.csv")
    assert man[0][:3] == ["name", "status", "object"] and [r[0] for r in man[1:]] == sorted(NAMES)
    assert all(r[1] == "ok" and r[-1] == "" for r in man[1:])
    for r in man[1:]:
        assert r[9] == hashlib.sha256((d / "MuS-Polar3D_Mat" / f"{r[0]}.mat").read_bytes()).hexdigest()
    readme = (d / "README.md").read_text()
    assert "12 of 12 samples written" in readme and "--doses 0,30,60" in readme


@pytest.mark.slow
def test_doses_reuse_clean_and_ground_truth(reference):
    m = {k: scipy.io.loadmat(reference / "MuS-Polar3D_Mat" / f"Vase_left_{k}.mat") for k in (0, 3, 6)}
    side = [json.loads((reference / "MuS-Polar3D_Mat" / f"Vase_left_{k}.json").read_text()) for k in (0, 3, 6)]
    for k in (3, 6):
        assert np.array_equal(m[k]["CleanWater"], m[0]["images"])
        assert np.array_equal(m[k]["mask"], m[0]["mask"]) and np.array_equal(m[k]["depth"], m[0]["depth"])
        assert not np.array_equal(m[k]["images"], m[0]["images"])
    assert len({s["seed"] for s in side}) == 1 and side[1]["seed"] == P.derive_seed(11, "Vase", "left", 0)
    assert side[2]["sweep"]["correlated_sampling"] is True and "same seed" in side[2]["sweep"]["correlated_sampling_note"]


@pytest.mark.slow
def test_rerun_verifies_and_redoes_a_damaged_sample(reference, tmp_path, run_sweep):
    import shutil
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    (out / "MuS-Polar3D_Pol" / "Sphere_left_3" / "45.png").write_bytes(b"damaged")
    (out / "MuS-Polar3D_Mat" / "Vase_front_6.mat").unlink()
    r = run_sweep(out)
    assert r.exit_code == 0, r.output
    assert "10 already done, 2 rendered" in r.output
    assert tree(out) == tree(reference)


@pytest.mark.slow
def test_kill_9_and_resume_gives_the_same_tree(reference, tmp_path, run_sweep, sweep_cmd):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "simscatter.cli"] + sweep_cmd + ["--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / ".simscatter" / "journal.jsonl"
    t0 = time.time()
    while time.time() - t0 < 120 and proc.poll() is None:
        if journal.exists() and b'"status": "ok"' in journal.read_bytes():
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert journal.exists()
    assert not (out / "manifest.csv").exists(), "the run finished before the kill: the test proves nothing"
    r = run_sweep(out)
    assert r.exit_code == 0, r.output
    assert tree(out) == tree(reference)
    assert not [p for p in out.rglob(".staging-*")]


@pytest.mark.slow
def test_kill_9_while_a_sample_is_being_written_and_resume_gives_the_same_tree(reference, tmp_path, run_sweep,
                                                                              sweep_cmd):
    """Samples are written on a thread while the next renders: killed while a staging folder is
    open (a write in flight), the rerun redoes what did not land and ends with the same bytes."""
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "simscatter.cli"] + sweep_cmd + ["--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0, seen = time.time(), None
    while time.time() - t0 < 120 and proc.poll() is None and seen is None:
        if out.is_dir():
            seen = next((e.name for e in os.scandir(out) if e.name.startswith(".staging-")), None)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert seen, "no write was caught in flight: the test proves nothing"
    assert not (out / "manifest.csv").exists()
    r = run_sweep(out)
    assert r.exit_code == 0, r.output
    assert tree(out) == tree(reference)
    assert not [p for p in out.rglob(".staging-*")]


def test_second_run_on_the_same_folder_is_refused(tmp_path, variant, run_sweep):
    out = tmp_path / "locked"
    (out / ".simscatter").mkdir(parents=True)
    fd = os.open(out / ".simscatter" / "lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.pwrite(fd, b"4242\n", 0)
    try:
        r = run_sweep(out)
    finally:
        os.close(fd)
    assert r.exit_code == 2 and "another simscatter run (pid 4242)" in r.output
    assert not (out / "MuS-Polar3D_Mat").exists()


def _ball_and_junk(tmp_path):
    """An objects folder with a good mesh (ball.ply) and an unreadable one (junk.stl)."""
    import trimesh
    objs = tmp_path / "objs"
    objs.mkdir()
    trimesh.creation.icosphere(subdivisions=2).export(objs / "ball.ply")
    (objs / "junk.stl").write_bytes(b"solid x\n garbage garbage\n")
    (objs / "objects.csv").write_text("file,material\nball.ply,resin\njunk.stl,glazed_ceramic\n")
    return objs


def test_broken_mesh_fails_its_samples_the_rest_go_on(tmp_path, variant, quick_scene, cli):
    objs = _ball_and_junk(tmp_path)
    out = tmp_path / "out"
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", str(objs), "--views", "front",
             "--doses", "0,30", "--out", str(out)] + TINY)
    assert r.exit_code == 1, r.output
    assert "2 of 4 samples failed" in r.output
    man = {row[0]: row for row in _rows(out / "manifest.csv")[1:]}
    assert man["Ball_front_3"][1] == "ok"
    assert man["Junk_front_0"][1] == "failed" and "junk.stl" in man["Junk_front_3"][-1]
    assert [r[0] for r in _rows(out / "all_list_withoutcleanwater.csv")[1:]] == ["Ball_front_3.mat"]
    assert not (out / "MuS-Polar3D_Mat" / "Junk_front_3.mat").exists()
    assert sorted(p.name for p in (out / "MuS-Polar3D_3D").iterdir()) == ["Ball.obj"]
    assert "Junk_front_3: SpecError" in (out / "README.md").read_text()


@pytest.mark.parametrize("extra,needle", [
    (["--objects", "sphere:marble"], "unknown material"),
    (["--objects", "dodecahedron"], "neither a built-in shape"),
    (["--objects", "sphere,sphere"], "two objects are named 'Sphere'"),
    (["--doses", "10,20"], "must start at 0"),
    (["--views", "under"], "unknown view"),
    (["--split", "8:1"], "three ratios"),
    (["--workers", "0"], "--workers = 0 must be >= 1"),
])
def test_bad_input_exit_2_nothing_written(tmp_path, extra, needle, cli, sweep_cmd):
    out = tmp_path / "bad"
    r = cli(sweep_cmd + extra + ["--out", str(out)])
    assert r.exit_code == 2, r.output
    assert needle in r.output and "simscatter: error:" in r.output
    assert not out.exists()


@pytest.mark.slow
def test_other_inputs_into_a_finished_folder_are_refused(reference, tmp_path, cli, sweep_cmd):
    import shutil
    out = tmp_path / "other"
    shutil.copytree(reference, out)
    r = cli(sweep_cmd[:-1] + ["8", "--out", str(out)])  # --spp 8
    assert r.exit_code == 2 and "holds a sweep with other inputs" in r.output


@pytest.mark.slow
def test_pretrain_records_the_sampled_parameters(tmp_path, variant, quick_scene, cli):
    out = tmp_path / "pre"
    r = cli(["pretrain", "--scene", str(quick_scene), "--objects", "sphere,torus:unglazed_ceramic",
             "--count", "2", "--seed", "9", "--out", str(out)] + TINY)
    assert r.exit_code == 0, r.output
    lst = [row[0] for row in _rows(out / "all_list_withoutcleanwater.csv")[1:]]
    assert len(lst) == 2 and lst[0].startswith("Sphere00000_") and lst[1].startswith("Torus00001_")
    side = json.loads((out / "MuS-Polar3D_Mat" / lst[1].replace(".mat", ".json")).read_text())
    sampled = side["sweep"]["sampled"]
    assert side["dose_ml"] == pytest.approx(sampled["dose_ml"]) and 5 <= side["dose_ml"] <= 60
    assert side["material"]["name"] == "unglazed_ceramic"
    assert side["material"]["roughness"] == pytest.approx(sampled["material"]["roughness"])
    assert side["scene"]["object"]["size_m"] == pytest.approx(sampled["scene_overrides"]["object.size_m"])
    assert side["view"] == sampled["view"]
    assert side["texture"]["level"] == sampled["scene_overrides"]["object.texture"] in P.PRETRAIN_TEXTURE_LEVELS


# ---- parallel ------------------------------------------------------------------------------------

def _die_once(marker_dir, job, out, skip=(), threads=None, on_sample=None):
    """A job function whose first call (of any job) kills its worker process."""
    from simscatter.sweep.worker import run_job
    marker = Path(marker_dir) / "died"
    if not marker.exists():
        marker.write_text("x")
        os._exit(1)
    return run_job(job, out, skip, threads, on_sample)


@pytest.mark.slow
def test_process_pool_same_bytes_and_dead_worker_retried(reference, tmp_path, quick_scene):
    from simscatter.sweep.executors import ProcessPool
    from simscatter.sweep.run import run_plan
    plan = P.plan_sweep(str(quick_scene), P.parse_objects("sphere,vase:glazed_ceramic", "resin"), views=["front", "left"],
                        base_overrides={"render.width_px": 24, "render.height_px": 20, "render.spp": 4,
                                        "render.seed": 11, "medium.dose_levels_ml": [0.0, 30.0, 60.0]},
                        global_seed=11)
    (tmp_path / "m").mkdir()
    out = tmp_path / "pool"
    # the README's command line is the CLI's; compare the samples and lists, not the README
    s = run_plan(plan, out, ProcessPool(2, fn=functools.partial(_die_once, str(tmp_path / "m"))), progress=False)
    assert s.ok == 12, s
    a, b = tree(out), tree(reference)
    a.pop("README.md"), b.pop("README.md")
    assert a == b


@pytest.mark.slow
def test_two_worker_local_cluster_same_bytes(reference, tmp_path, run_sweep):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "dask"
    r = run_sweep(out, "--workers", "2", "--executor", "dask")
    assert r.exit_code == 0, r.output
    assert "dask" in r.output
    assert tree(out) == tree(reference)


@pytest.mark.slow
def test_dask_worker_that_dies_has_its_job_retried(tmp_path, variant, quick_scene):
    pytest.importorskip("dask.distributed")
    import cloudpickle
    from simscatter.sweep.executors import DaskExecutor
    from simscatter.sweep.run import run_plan
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    plan = P.plan_sweep(str(quick_scene), P.parse_objects("sphere", "resin"), views=["front"],
                        base_overrides={"render.width_px": 16, "render.height_px": 14, "render.spp": 4,
                                        "medium.dose_levels_ml": [0.0, 30.0]}, global_seed=1)
    (tmp_path / "m").mkdir()
    s = run_plan(plan, tmp_path / "out", DaskExecutor(2, fn=functools.partial(_die_once, str(tmp_path / "m"))),
                 progress=False)
    assert (tmp_path / "m" / "died").exists()
    assert s.ok == 2 and s.failed == 0


@pytest.mark.slow
def test_sweep_with_truth_feeds_the_evaluations_oracle(tmp_path, variant, quick_scene, cli):
    """--truth writes the oracle's maps for every turbid sample (checksummed like its other files),
    and `simscatter evaluate` on the sweep then scores the oracle instead of skipping it."""
    out = tmp_path / "t"
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere", "--views", "front",
             "--doses", "0,40", "--seed", "3", "--truth", "--out", str(out)] + TINY)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (out / "MuS-Polar3D_Truth").iterdir()) == ["Sphere_front_4.npz"]
    man = {row[0]: row for row in _rows(out / "manifest.csv")[1:]}
    assert man["Sphere_front_4"][8] == str(int(man["Sphere_front_0"][8]) + 1)  # one more file
    assert "--truth" in (out / "README.md").read_text() and "--truth True" not in (out / "README.md").read_text()
    ev = tmp_path / "ev"
    r = cli(["evaluate", "--dataset", str(out), "--method", "identity", "--method", "oracle",
             "--normals", "none", "--out", str(ev)])
    assert r.exit_code == 0, r.output
    report = (ev / "report.md").read_text()
    assert "oracle: skipped" not in report and "| Oracle | skipped |" not in report


@pytest.mark.slow
def test_pretrain_draws_pose_and_can_draw_turbidity_in_ntu(variant, quick_scene, cli):
    """Pose (yaw, tilt) is drawn in its ranges; with an NTU range each sample's dose is the one at
    which the scene's turbidity curve reads the drawn NTU."""
    from simscatter.config import load_scene
    from simscatter.medium import coefficients, dose_for_ntu
    objs = P.parse_objects("sphere", "resin")
    plan = P.plan_pretrain(str(quick_scene), objs, count=40, base_overrides={}, global_seed=4, ntu_range=(2.0, 15.0))
    spec = load_scene(quick_scene)
    ntus = []
    for j in plan.jobs:
        ov = json.loads(j.extra)["sampled"]["scene_overrides"]
        assert 0 <= ov["object.yaw_deg"] < 360 and -15 <= ov["object.tilt_deg"] <= 15
        ntus.append(coefficients(spec, json.loads(j.extra)["sampled"]["dose_ml"]).ntu)
    assert min(ntus) >= 2.0 - 1e-6 and max(ntus) <= 15.0 + 1e-6 and max(ntus) - min(ntus) > 8
    assert dose_for_ntu(spec, coefficients(spec, 30.0).ntu) == pytest.approx(30.0, rel=1e-9)
    with pytest.raises(SpecError, match="out of reach|below"):
        dose_for_ntu(spec, -1.0)
    r = cli(["pretrain", "--scene", str(quick_scene), "--objects", "sphere", "--count", "1",
             "--ntu-range", "5", "--out", "x"])
    assert r.exit_code == 2 and "--ntu-range" in r.output






# ---- one folder, one kind; changes the project made; inputs of unfinished samples (issue 28) ----

SMALL = ["sweep", "--scene", "quick", "--objects", "sphere", "--views", "front", "--doses", "0,30",
         "--seed", "5"] + TINY


@pytest.fixture(scope="module")
def small(tmp_path_factory, variant, cli):
    out = tmp_path_factory.mktemp("small") / "s"
    r = cli(SMALL + ["--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_render_and_sweep_refuse_each_others_folders(small, tmp_path, cli, quick_scene):
    import shutil
    out = tmp_path / "s"
    shutil.copytree(small, out)
    before = tree(out)
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "0", "--width", "16",
                                  "--height", "14", "--spp", "1", "--out", str(out)])
    assert r.exit_code == 2 and "holds a sweep" in r.output, r.output
    assert tree(out) == before
    loose = tmp_path / "loose"
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "0", "--width", "16",
                                  "--height", "14", "--spp", "1", "--out", str(loose)])
    assert r.exit_code == 0, r.output
    before = tree(loose)
    r = cli(SMALL + ["--out", str(loose)])
    assert r.exit_code == 2 and "holds samples a sweep did not make" in r.output, r.output
    assert tree(loose) == before


def test_enhance_is_no_damage_to_a_rerun(small, tmp_path, cli):
    import shutil
    out = tmp_path / "s"
    shutil.copytree(small, out)
    r = cli(["evaluate", "--dataset", str(out), "--method", "dcp", "--normals", "none",
                                  "--enhance", "dcp", "--heatmaps", "0", "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    mat = out / "MuS-Polar3D_Mat" / "Sphere_front_3.mat"
    enhanced = scipy.io.loadmat(mat)["enhanced_images"]
    assert not np.array_equal(enhanced, scipy.io.loadmat(mat)["images"])
    man = {row[0]: row for row in _rows(out / "manifest.csv")[1:]}
    assert man["Sphere_front_3"][9] == hashlib.sha256(mat.read_bytes()).hexdigest()
    r = cli(SMALL + ["--out", str(out)])
    assert r.exit_code == 0 and "2 already done, 0 rendered" in r.output, r.output
    assert np.array_equal(scipy.io.loadmat(mat)["enhanced_images"], enhanced)
    # an edit simscatter did not make is damage: rendered again, and the rerun says it replaces it
    arrays = {k: v for k, v in scipy.io.loadmat(mat).items() if not k.startswith("__")}
    arrays["images"] = arrays["images"] * 0.5
    scipy.io.savemat(mat, arrays)
    r = cli(SMALL + ["--out", str(out)])
    assert r.exit_code == 0 and "1 rendered by this run" in r.output, r.output
    assert "changed since this sweep wrote them (Sphere_front_3): rendering them again replaces" in r.output


def test_fixing_a_failed_mesh_and_rerunning_finishes_the_sweep(tmp_path, variant, cli, quick_scene):
    import trimesh
    objs = _ball_and_junk(tmp_path)
    out = tmp_path / "out"
    cmd = ["sweep", "--scene", str(quick_scene), "--objects", str(objs), "--views", "front", "--doses", "0,30",
           "--out", str(out)] + TINY
    assert cli(cmd).exit_code == 1
    ball = (out / "MuS-Polar3D_Mat" / "Ball_front_3.mat").read_bytes()
    trimesh.creation.box().export(objs / "junk.stl")
    r = cli(cmd)
    assert r.exit_code == 0 and "4/4 samples" in r.output and "2 already done, 2 rendered" in r.output, r.output
    assert (out / "MuS-Polar3D_Mat" / "Ball_front_3.mat").read_bytes() == ball
    # a finished sample's input may not change
    (objs / "ball.ply").write_bytes(b"")
    trimesh.creation.icosphere(subdivisions=3).export(objs / "ball.ply")
    r = cli(cmd)
    assert r.exit_code == 2 and "holds a sweep with other inputs" in r.output and "ball.ply" in r.output, r.output


def test_a_full_disk_fails_the_rest_unrendered_and_a_rerun_finishes(reference, tmp_path, monkeypatch, run_sweep):
    """Once the output's disk has no room for an object-view, the jobs left fail in seconds without
    rendering, say why and how to go on; freeing space and rerunning gives the reference's bytes."""
    import shutil

    import simscatter.object_view as ov
    out = tmp_path / "full"
    real_usage, real_render = shutil.disk_usage, ov.render_object_view
    renders = []

    def usage(path):   # room for the first object-view only: none once a sample has landed
        u = real_usage(path)
        full = any((out / "MuS-Polar3D_Mat").glob("*.mat"))
        return u._replace(free=0 if full else u.free)

    def counted(*a, **k):
        renders.append(k.get("label"))
        return real_render(*a, **k)
    monkeypatch.setattr(shutil, "disk_usage", usage)
    monkeypatch.setattr(ov, "render_object_view", counted)
    r = run_sweep(out)
    assert r.exit_code == 1, r.output
    assert len(renders) == 1, renders
    assert "9 of 12 samples failed" in r.output
    assert "9 of them did not fit on the disk" in r.output and "rerun the same command to resume" in r.output
    rows = {row[0]: row for row in _rows(out / "manifest.csv")[1:]}
    failed = [n for n, row in rows.items() if row[1] == "failed"]
    assert len(failed) == 9 and all("not enough free space" in rows[n][-1] for n in failed)
    assert not [p for p in out.rglob("*") if p.name.startswith((".staging-", ".tmp-"))]
    monkeypatch.undo()
    r = run_sweep(out)
    assert r.exit_code == 0 and "3 already done, 9 rendered" in r.output, r.output
    assert tree(out) == tree(reference)


def test_ctrl_c_is_exit_130_and_says_how_to_resume(tmp_path, monkeypatch, cli):
    import simscatter.sweep.run as run_mod

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(run_mod, "run_plan", interrupted)
    r = cli(SMALL + ["--out", str(tmp_path / "o")])
    assert r.exit_code == 130, r.output
    assert "interrupted" in r.output and "rerun the same command to resume" in r.output
    assert "Aborted!" not in r.output


def test_one_rule_for_k_in_sweeps_and_renders(quick_scene):
    """k = dose / 10 ml wherever the dose is a multiple of 10 ml (the real dataset's names), in a
    sweep whatever its --doses and in a single render; other doses get free indices above."""
    from simscatter.writers.naming import K_RULE, dose_indices, sample_index
    from simscatter.writers.sidecar import CONVENTIONS
    ks = {tuple(d): [s.k for s in P.plan_sweep(str(quick_scene), P.parse_objects("sphere", "resin"), views=["front"],
                                                 base_overrides={"medium.dose_levels_ml": d}, global_seed=1
                                                 ).jobs[0].samples] for d in ([0, 30], [0, 20, 40, 60], [0, 5, 10])}
    assert ks == {(0, 30): [0, 3], (0, 20, 40, 60): [0, 2, 4, 6], (0, 5, 10): [0, 2, 1]}
    assert sample_index(30.0, [0, 10]) == 3 and sample_index(30.0, [0, 30]) == 3
    levels = [0, 15, 30]
    assert sample_index(15.0, levels) == dose_indices(levels)[1] == 4   # as a sweep over the levels names it
    with pytest.raises(SpecError, match="pass --index K"):
        sample_index(25.0, [0, 10])
    assert sample_index(25.0, [0, 10], 7) == 7
    assert CONVENTIONS["dose_index"] == K_RULE and "multiple of 10 ml" in K_RULE
