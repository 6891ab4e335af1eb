"""The reliability guarantees of README.md's "Guarantees" section (issue 17): a dataset cannot be
silently mixed, corrupted or orphaned. Kill and race tests run real processes."""
import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io


TINY = ["--width", "16", "--height", "14", "--spp", "4"]


def _one_line_error(r, needle=""):
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("simscatter: error:") and needle in lines[0], r.output


def _leftovers(d: Path) -> list:
    return [p for p in d.rglob("*") if p.name.startswith((".tmp-", ".staging-", ".old-", ".probe-"))]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"  # a zombie has exited (it only waits to be reaped)


def _children(pid: int) -> set:
    out = set()
    for st in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = st.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.add(int(st.parent.name))
    return out


def _rss_mb(pid: int) -> float:
    try:
        line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("VmRSS:"))
    except (FileNotFoundError, StopIteration):
        return 0.0
    return int(line.split()[1]) / 1024


# ---- 1: the fingerprint covers the inputs' contents -------------------------------------------

@pytest.mark.slow
def test_edited_scene_base_or_replaced_mesh_is_refused_not_mixed(tmp_path, variant, repo_root, cli):
    import trimesh
    for name in ("quick.toml", "mus_polar3d.toml"):
        shutil.copy(repo_root / "scenes" / name, tmp_path / name)
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "ball.ply")
    args = ["sweep", "--scene", str(tmp_path / "quick.toml"), "--objects", str(tmp_path / "ball.ply"),
            "--views", "front", "--doses", "0,30", "--out", str(tmp_path / "out")] + TINY
    assert cli(args).exit_code == 0
    base = (tmp_path / "mus_polar3d.toml").read_text()
    edited = re.sub(r"(?m)^exposure_gain = [0-9.]+", "exposure_gain = 9.5", base)
    assert edited != base
    (tmp_path / "mus_polar3d.toml").write_text(edited)
    r = cli(args)  # the edit is in the scene's base file
    _one_line_error(r, "mus_polar3d.toml")
    (tmp_path / "mus_polar3d.toml").write_text(base)
    trimesh.creation.box().export(tmp_path / "ball.ply")  # the mesh replaced in place
    _one_line_error(cli(args), "ball.ply")
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "ball.ply")
    r = cli(args)  # the same contents again: resumes, nothing to do
    assert r.exit_code == 0 and "2 already done" in r.output, r.output


# ---- 2: every writing command takes the folder's lock ----------------------------------------

@pytest.mark.slow
def test_render_into_a_running_sweeps_folder_is_refused(tmp_path, variant, quick_scene, cli):
    from simscatter.sweep.state import verified
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "simscatter.cli", "sweep", "--scene", str(quick_scene), "--objects",
           "sphere,vase", "--views", "front", "--doses", "0,30", "--out", str(out)] + TINY
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / ".simscatter" / "journal.jsonl"
    t0 = time.time()
    while time.time() - t0 < 120 and proc.poll() is None and not journal.exists():
        time.sleep(0.02)
    try:
        assert proc.poll() is None and not (out / "manifest.csv").exists(), "the sweep ended: proves nothing"
        r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--index", "1",
                 "--out", str(out)] + TINY)
        _one_line_error(r, f"another simscatter run (pid {proc.pid})")
        assert proc.poll() is None, "the sweep ended before render was refused: proves nothing"
    finally:
        assert proc.wait(timeout=300) == 0
    recs = [json.loads(ln) for ln in journal.read_text().splitlines()]
    assert recs and all(verified(out, r) for r in recs)  # every sample still hashes as the sweep wrote it


def test_every_writing_command_takes_the_folder_lock(tmp_path, quick_scene, cli):
    from test_descatter import _write_dataset
    ds = _write_dataset(tmp_path / "ds")
    held = tmp_path / "held"
    code = ("import sys, time\nfrom simscatter._outdir import Lock\n"
            "locks = [Lock(p).__enter__() for p in sys.argv[1:]]\nprint('locked', flush=True)\ntime.sleep(120)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(held), str(ds)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        quick = ["--scene", str(quick_scene)]
        for args in (["render", *quick, "--out", str(held)] + TINY,
                     ["sweep", *quick, "--objects", "sphere", "--views", "front", "--out", str(held)] + TINY,
                     ["pretrain", *quick, "--objects", "sphere", "--count", "1", "--out", str(held)] + TINY,
                     ["validate", *quick, "--quick", "--out", str(held)],
                     ["evaluate", "--dataset", str(ds), "--method", "identity", "--out", str(held)],
                     ["evaluate", "--dataset", str(ds), "--method", "identity", "--enhance", "identity",
                      "--out", str(tmp_path / "rep")]):
            _one_line_error(cli(args), f"another simscatter run (pid {holder.pid})")
        assert sorted(p.name for p in held.iterdir()) == [".simscatter"]
    finally:
        holder.kill()
        holder.wait()


# ---- 3: medium --plot ---------------------------------------------------------------------------

def test_medium_plot_needs_a_png_name_and_writes_a_png(tmp_path, quick_scene, cli):
    scene = ["medium", "--scene", str(quick_scene), "--doses", "0,30"]
    r = cli(scene + ["--plot", str(tmp_path / "plot")])
    _one_line_error(r, "--plot")
    r = cli(scene + ["--plot", str(tmp_path / "p.svgx")])
    _one_line_error(r, "--plot")
    assert sorted(tmp_path.iterdir()) == []
    r = cli(scene + ["--plot", str(tmp_path / "p.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png"]


# ---- 4: meshes with non-finite vertices ----------------------------------------------------------

def test_mesh_with_a_nan_vertex_is_refused_not_holed(tmp_path, quick_scene, cli):
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2)
    v = m.vertices.copy()
    v[3] = np.nan
    trimesh.Trimesh(v, m.faces, process=False).export(tmp_path / "holed.obj")
    r = cli(["render", "--scene", str(quick_scene), "--mesh", str(tmp_path / "holed.obj"),
             "--dose-ml", "30", "--index", "1", "--out", str(tmp_path / "out")] + TINY)
    _one_line_error(r, "1 vertices with non-finite")
    assert not (tmp_path / "out").exists()


# ---- 5 and 11: evaluate validates each sample -------------------------------------------------------

def _hang(images, meta):
    """A method that starts a child and hangs: both must be killed by the timeout."""
    p = subprocess.Popen(["sleep", "300"])
    Path(os.environ["SIMSCATTER_TEST_PIDS"], f"{p.pid}").write_text("")
    time.sleep(300)


def _exits(images, meta):
    sys.exit(3)


@pytest.mark.slow
def test_evaluate_reports_bad_samples_and_runaway_methods_and_goes_on(tmp_path, monkeypatch, cli):
    from test_descatter import _write_dataset
    ds = _write_dataset(tmp_path / "ds")
    mat = ds / "MuS-Polar3D_Mat"
    good = scipy.io.loadmat(mat / "Hemi_front_1.mat")
    arrays = {k: v for k, v in good.items() if not k.startswith("__")}
    arrays["mask"] = arrays["mask"].astype(bool)

    def variant_of(name, **change):
        scipy.io.savemat(mat / f"{name}_front_1.mat", dict(arrays, **change))
    nan_clean = arrays["CleanWater"].copy()
    nan_clean[3, 4, 1] = np.nan
    variant_of("NanClean", CleanWater=nan_clean)
    variant_of("BadJson")
    (mat / "BadJson_front_1.json").write_text('{"dose_ml": 1')
    variant_of("NotObject")
    (mat / "NotObject_front_1.json").write_text("[1, 2]")
    variant_of("EmptyMask", mask=np.zeros_like(arrays["mask"]))
    variant_of("WrongMask", mask=arrays["mask"][:-1])
    variant_of("BadTruth")
    (ds / "MuS-Polar3D_Truth" / "BadTruth_front_1.npz").write_bytes(b"PK\x03\x04 truncated")
    variant_of("Tiny", images=arrays["images"][:8, :8], CleanWater=arrays["CleanWater"][:8, :8],
               mask=arrays["mask"][:8, :8], I_Normal_gt=arrays["I_Normal_gt"][:8, :8])
    pids = tmp_path / "pids"
    pids.mkdir()
    monkeypatch.setenv("SIMSCATTER_TEST_PIDS", str(pids))
    shell_hang = f"sleep 300 & echo $! > {pids}/shell-$$; wait; cp {{input}} {{output}}"
    out = tmp_path / "rep"
    t0 = time.monotonic()
    r = cli(["evaluate", "--dataset", str(ds), "--out", str(out), "--normals", "none",
             "--method", "identity", "--method", "test_guarantees:_exits",
             "--method", "test_guarantees:_hang", "--method", shell_hang, "--timeout", "1.5"])
    seconds = time.monotonic() - t0
    assert r.exit_code == 1, r.output  # finished, some samples failed
    rows = list(__import__("csv").DictReader(open(out / "image_metrics.csv")))
    by = {(x["name"], x["method"]): x for x in rows}
    reasons = {"NanClean": "non-finite values (NaN/Inf) in 'CleanWater'", "BadJson": "not readable JSON",
               "NotObject": "not a sample sidecar", "EmptyMask": "mask is empty", "WrongMask": "do not match",
               "BadTruth": "not a readable truth file", "Tiny": "smaller than SSIM"}
    report = (out / "report.md").read_text()
    for obj, why in reasons.items():
        row = by[(f"{obj}_front_1", "identity")]
        assert row["status"] == "failed" and why in row["message"], row
        assert f"| {obj}_front_1 |" in report
    from simscatter.descatter.metrics import IMAGE_KEYS
    assert all(np.isfinite(float(x[k])) for x in rows for k in IMAGE_KEYS if x[k])  # no 'nan' anywhere
    assert " nan " not in report and " nan (" not in report
    for k in (1, 2):
        name = f"Hemi_front_{k}"
        assert by[(name, "identity")]["status"] == "ok"
        assert "sys.exit(3)" in by[(name, "test_guarantees:_exits")]["message"]
        assert "timed out after 1.5 s" in by[(name, "test_guarantees:_hang")]["message"]
        assert "timed out after 1.5 s" in by[(name, shell_hang)]["message"]
    assert seconds < 60
    started = [int(p.read_text()) if p.name.startswith("shell-") else int(p.name) for p in pids.iterdir()]
    assert len(started) == 4  # two samples x (the Python method's child, the shell's background sleep)
    time.sleep(0.5)
    assert not [p for p in started if _alive(p)], "a method's child outlived its timeout"


# ---- 6: kill -9 mid-write leaves no temporary anywhere after the rerun ----------------------------

@pytest.mark.slow
def test_temporaries_of_a_killed_write_in_3d_and_truth_are_cleaned(tmp_path, variant, quick_scene, cli):
    out = tmp_path / "out"
    for rel in ("MuS-Polar3D_3D/Sphere.obj", "MuS-Polar3D_Truth/Sphere_front_1.npz"):
        code = ("import os, signal, sys\nfrom simscatter._atomic import atomic_path\n"
                "with atomic_path(sys.argv[1]) as tmp:\n    open(tmp, 'wb').write(b'half')\n"
                "    os.kill(os.getpid(), signal.SIGKILL)\n")
        p = subprocess.run([sys.executable, "-c", code, str(out / rel)])
        assert p.returncode == -signal.SIGKILL
    assert len(_leftovers(out)) == 2
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere", "--views", "front",
             "--doses", "0,30", "--out", str(out)] + TINY)
    assert r.exit_code == 0, r.output
    assert _leftovers(out) == [] and sorted(p.name for p in (out / "MuS-Polar3D_3D").iterdir()) == ["Sphere.obj"]


# ---- 7: a coordinator's workers die with it ---------------------------------------------------------

@pytest.mark.slow
def test_kill_9_of_a_pool_sweep_ends_its_workers(tmp_path, quick_scene):
    out = tmp_path / "pool"
    cmd = [sys.executable, "-m", "simscatter.cli", "sweep", "--scene", str(quick_scene), "--objects", "sphere,vase,torus",
           "--views", "front,left", "--doses", "0,30", "--workers", "2", "--executor", "process",
           "--out", str(out)] + TINY
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    kids = set()
    while time.time() - t0 < 120 and proc.poll() is None:
        kids |= _children(proc.pid)
        if len(kids) >= 3 and sum(_rss_mb(p) > 150 for p in kids) >= 2:  # 2 workers with Mitsuba loaded + tracker
            break
        time.sleep(0.05)
    assert proc.poll() is None and len(kids) >= 3, "the sweep ended before the kill: proves nothing"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    t0 = time.time()
    while time.time() - t0 < 15 and any(_alive(p) for p in kids):
        time.sleep(0.1)
    assert not [p for p in kids if _alive(p)], f"left running: {kids}"
    print(f"pool workers gone {time.time() - t0:.2f} s after the coordinator's kill -9")


# ---- 8: a failed start does not bind the folder --------------------------------------------------

class _Unreachable:
    name = "unreachable"

    def run(self, tasks, out, on_records):
        raise OSError(errno.ECONNREFUSED, "Timed out trying to connect to tcp://127.0.0.1:1")


def test_failed_start_leaves_nothing_and_the_folder_open(tmp_path, variant, quick_scene, cli):
    from simscatter.sweep import plan as P
    from simscatter.sweep.run import run_plan
    objs = P.parse_objects("sphere", "resin")
    ovr = {"render.width_px": 16, "render.height_px": 14, "render.spp": 4}
    plan = P.plan_sweep(str(quick_scene), objs, views=["front"], base_overrides=ovr, global_seed=1)
    out = tmp_path / "out"
    with pytest.raises(OSError):
        run_plan(plan, out, _Unreachable(), progress=False)
    assert not out.exists()
    out.mkdir()
    with pytest.raises(OSError):
        run_plan(plan, out, _Unreachable(), progress=False)
    assert list(out.iterdir()) == []
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere", "--views", "front",
             "--doses", "0,30", "--seed", "2", "--out", str(out)] + TINY)  # other inputs
    assert r.exit_code == 0, r.output


# ---- 9: a full disk during render ----------------------------------------------------------------

def test_full_disk_during_render_writes_both_samples_or_neither(tmp_path, monkeypatch, variant, quick_scene, cli):
    real = Path.write_bytes
    mats = []

    def full_after_one_mat(self, data):
        if self.suffix == ".mat":
            mats.append(self)
            if len(mats) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)
    monkeypatch.setattr(Path, "write_bytes", full_after_one_mat)
    out = tmp_path / "out"
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--index", "1",
                                  "--out", str(out)] + TINY)
    # the render's progress notes (after 3 s, on a loaded machine) come before the one error line
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("simscatter: render:")]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert lines[0].startswith("simscatter: error:") and "No space left on device" in lines[0]
    assert str(out) in r.output and "Sphere_front_" in r.output
    m = out / "MuS-Polar3D_Mat"
    # both or neither (the disk filled while staging the second sample: the first never lands either)
    assert not (m / "Sphere_front_0.mat").exists() and not (m / "Sphere_front_1.mat").exists()
    assert not list((out / "MuS-Polar3D_Pol").iterdir())
    assert _leftovers(out) == []


# ---- 10: bad input to render leaves no folder -----------------------------------------------------

@pytest.mark.parametrize("case", ["missing mesh", "no object name", "conductor", "bad stock", "bad curve"])
def test_bad_input_to_render_leaves_no_out_folder(tmp_path, case, quick_scene, repo_root, cli):
    scene, extra = quick_scene, []
    if case == "missing mesh":
        extra = ["--mesh", str(tmp_path / "nope.obj")]
    elif case == "no object name":
        extra = ["--name", "___"]
    elif case == "conductor":
        (tmp_path / "metal.toml").write_text('name = "metal"\nmodel = "conductor"\nior = 1.5\ndiffuse_albedo = 0.5\n'
                                             'roughness = 0.1\nspecular_weight = 0.5\n')
        extra = ["--material", str(tmp_path / "metal.toml")]
    else:
        shutil.copy(repo_root / "scenes" / "mus_polar3d.toml", tmp_path / "mus_polar3d.toml")
        key = 'stock = "nosuch.toml"' if case == "bad stock" else 'turbidity_curve = "nosuch.csv"'
        (tmp_path / "s.toml").write_text(f'base = "mus_polar3d.toml"\nname = "s"\n[medium]\n{key}\n')
        scene = tmp_path / "s.toml"
    out = tmp_path / "out"
    r = cli(["render", "--scene", str(scene), "--dose-ml", "30", "--index", "1",
             "--out", str(out)] + TINY + extra)
    _one_line_error(r)
    assert not out.exists()


# ---- 12 and 13: input errors are one line, exit 2, before anything is written ---------------------

@pytest.mark.parametrize("args, needle", [
    (["pretrain", "--objects", "sphere", "--count", "1", "--ntu-range", "5,1e9"], "out of reach"),
    (["pretrain", "--objects", "sphere", "--count", "1", "--dose-range", "40000,50000"], "water volume"),
    (["sweep", "--objects", "sphere", "--doses", "0,40000"], "water volume"),
    (["sweep", "--objects", "sphere", "--views", "front,front"], "each view once"),
    (["sweep", "--objects", "sphere", "--views", ","], "no views"),
    (["render", "--spp", "4.5"], "'--spp'"),
    (["render", "--dose-ml", "abc"], "--dose-ml = 'abc' must be a number"),
    (["sweep", "--objects", "sphere", "--spp", "x"], "'--spp'"),
    (["render", "--mesh", "nope.obj", "--width", "1224", "--height", "1024"], "mesh file not found"),  # before the size line
    (["sweep", "--objects", "sphere", "--doses", "10,30"], "--doses = '10,30' must start at 0"),
])
def test_input_errors_are_one_line_exit_2_nothing_written(tmp_path, args, needle, quick_scene, cli):
    out = tmp_path / "out"
    r = cli(args[:1] + ["--scene", str(quick_scene), "--out", str(out)] + args[1:])
    _one_line_error(r, needle)
    assert not out.exists()


@pytest.mark.filterwarnings("error::RuntimeWarning")  # on main they printed before the error
def test_out_naming_a_file_and_an_absurd_calibration_are_one_line(tmp_path, quick_scene, cli):
    (tmp_path / "f").write_text("x")
    _one_line_error(cli(["render", "--scene", str(quick_scene), "--out", str(tmp_path / "f")]),
                    "is a file")
    (tmp_path / "huge.csv").write_text("dose_ml,ntu\n0,1e300\n10,1e308\n20,1.7e308\n")
    _one_line_error(cli(["medium", "--scene", str(quick_scene), "--doses", "0,10",
                         "--calibrate", str(tmp_path / "huge.csv")]), "concentration_scale")


# ---- 14: a set too large to plan is refused at once; a long run says how long first ---------------

@pytest.mark.slow
def test_huge_count_is_refused_before_planning_and_runs_say_what_they_write(tmp_path, variant, quick_scene, cli):
    import resource
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.monotonic()
    r = cli(["pretrain", "--scene", str(quick_scene), "--objects", "sphere", "--count", "100000000",
             "--out", str(tmp_path / "out")])
    _one_line_error(r, "GiB to plan")
    assert time.monotonic() - t0 < 10 and resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 200_000
    assert not (tmp_path / "out").exists()
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere", "--views", "front",
                                  "--doses", "0,30", "--out", str(tmp_path / "small")] + TINY)
    # no time from a stale rate (the bar's ETA is measured); the size of what lands, an upper bound
    assert r.exit_code == 0 and "2 samples at 16x14 px, 4 spp: up to 0.0296 MB per sample's .mat" in r.output, r.output
    mats = sorted((tmp_path / "small" / "MuS-Polar3D_Mat").glob("*.mat"))
    assert len(mats) == 2 and all(p.stat().st_size <= 1.1 * 16 * 14 * 132 + 4096 for p in mats)


def test_messages_name_what_the_user_typed_not_internals(tmp_path, quick_scene, cli):
    from simscatter.descatter.evaluate import run
    from simscatter.descatter.methods import load_method
    r = cli(["medium", "--scene", str(quick_scene), "--stock", "mayonnaise"])
    _one_line_error(r, "unknown stock 'mayonnaise'")
    assert "load_stock" not in r.output and "stock TOML file" in r.output
    o = run(load_method("test_descatter:raises"), np.zeros((4, 4, 4)), {}, (4, 4, 4))
    assert o.status == "failed" and o.message == "RuntimeError: boom"
    helps = {cmd: cli([cmd, "--help"]).output for cmd in ("evaluate", "calibrate")}
    assert "three renders per turbid sample" in helps["evaluate"] and "one render per sample" not in helps["evaluate"]
    assert "exposure gain is held" in " ".join(helps["calibrate"].split())


def test_atomic_writes_leave_no_temporary_and_keep_the_usual_mode(tmp_path):
    import stat
    from simscatter._atomic import FILE_MODE, atomic_path, atomic_write
    p = atomic_write(tmp_path / "a.csv", b"x\n")
    assert p.read_bytes() == b"x\n" and stat.S_IMODE(p.stat().st_mode) == FILE_MODE
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "a.csv") as tmp:
            Path(tmp).write_bytes(b"half")
            raise RuntimeError("killed mid-write")
    assert p.read_bytes() == b"x\n" and sorted(q.name for q in tmp_path.iterdir()) == ["a.csv"]
