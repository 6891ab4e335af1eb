"""The GPU path's known costs, checked on whichever JIT variant runs the tests (LLVM here): no new
kernel for a capture with another dose, pose and seed; renders past Mitsuba's samples-per-launch
limit split into passes; and ``make gpu-check`` (simscatter/bench/gpu_check.py) itself."""
from __future__ import annotations

import json

import numpy as np
import pytest

from simscatter.bench import gpu_check
from simscatter.render import stokes


def test_second_capture_compiles_no_new_kernel(jit):
    """Default rig, 32x27 px: the second capture (10 ml instead of 30, yaw 25 deg, left view, seed 2)
    launches only kernels the first launched. The control: a second capture that also changes
    max_depth (a literal in the integrator's loop) does launch a new kernel, so the check can fail."""
    r = gpu_check.second_capture_kernels()
    assert r["kernels_second"] >= 10
    assert r["new_kernels"] == [], r["new_kernels"]
    control = gpu_check.second_capture_kernels(also={"render.max_depth": 40})
    assert control["new_kernels"], "a changed max_depth should trace a new render kernel"


def test_pass_plan():
    """One launch under the limit; else the fewest passes under it, equal ones the sampler keeps."""
    assert stokes.pass_plan(64, 1000, limit=64_000) == [64]
    assert stokes.pass_plan(64, 1000, limit=20_000) == [16, 16, 16, 16]          # 20 spp per launch
    assert stokes.pass_plan(7, 1000, limit=3_000) == [3, 2, 2]
    square = lambda k: int(round(k ** 0.5)) ** 2 == k                          # a stratified sampler
    assert stokes.pass_plan(36, 1000, limit=20_000, keeps=square) == [9, 9, 9, 9]  # not 18 + 18
    plan = stokes.pass_plan(4096, 1224 * 1024)                                  # 5.1e9 samples > 2^32
    assert len(plan) > 1 and sum(plan) == 4096 and max(plan) * 1224 * 1024 <= stokes.MAX_SAMPLES_PER_LAUNCH
    with pytest.raises(ValueError):
        stokes.pass_plan(4, 10_000, limit=5_000)
    assert len({stokes.pass_seed(5, k) for k in range(8)} | {5, 6}) == 10      # distinct, not seed + k


def test_render_stokes_splits_past_the_launch_limit(jit, quick_spec, monkeypatch):
    """With the limit at 4 spp for this frame, a 16 spp render is four 4 spp launches (none above
    the limit) whose seeds and average are those of pass_seed and pass_plan, and the scene's
    sampler still takes 16 samples afterwards."""
    import mitsuba as mi
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    spec = quick_spec.with_overrides({"render.width_px": 16, "render.height_px": 12})
    scene = Shot(spec, load_material(spec.object.material), "front", 30.0).scene(spp=16)
    px = 16 * 12
    launches = []
    render = mi.render

    def counted(scene, seed=0, spp=0, **kw):
        launches.append((seed, spp))
        return render(scene, seed=seed, spp=spp, **kw)
    monkeypatch.setattr(mi, "render", counted)
    monkeypatch.setattr(stokes, "MAX_SAMPLES_PER_LAUNCH", 4 * px + 3)
    split = stokes.render_stokes(scene, seed=9, spp=16)
    assert launches == [(stokes.pass_seed(9, k), 4) for k in range(4)]
    assert stokes.sample_count(scene) == 16
    manual = np.mean([stokes.render_stokes(scene, seed=stokes.pass_seed(9, k), spp=4) for k in range(4)], axis=0)
    assert np.allclose(split, manual, rtol=1e-6, atol=1e-9)
    monkeypatch.setattr(stokes, "MAX_SAMPLES_PER_LAUNCH", 2**32 - 1)
    launches.clear()
    one = stokes.render_stokes(scene, seed=9, spp=16)
    assert launches == [(9, 16)]
    assert abs(split[..., 0].mean() - one[..., 0].mean()) < 0.1 * one[..., 0].mean()
    assert not np.allclose(split, one)                                          # other samples, same scene


def test_compare_means_flags_a_shift():
    """Region means within 3 standard errors pass; the same values shifted by 10 of them fail."""
    rng = np.random.default_rng(4)
    ref_rows = 1.0 + 0.01 * rng.standard_normal((16, 2, 3))
    ref = {"mean": ref_rows.mean(0).tolist(), "standard_error": (ref_rows.std(0, ddof=1) / 4).tolist()}
    rows = 1.0 + 0.01 * rng.standard_normal((16, 2, 3))
    assert gpu_check.compare_means(rows, ref)["ok"]
    bad = gpu_check.compare_means(rows + 10 * 0.01 * np.sqrt(2) / 4, ref)
    assert not bad["ok"] and bad["max_abs_z"] > 5


def test_reference_values_are_stored():
    """The stored LLVM reference: its render, seeds (not the check's), finite means and errors."""
    ref = json.loads(gpu_check.STORED.read_text())
    assert ref["variant"].startswith("llvm") and ref["spp"] == gpu_check.REF_SPP
    assert not set(ref["seeds"]) & set(gpu_check.CHECK_SEEDS)
    m, se = np.array(ref["mean"]), np.array(ref["standard_error"])
    assert m.shape == se.shape == (2, 3) and np.all(np.isfinite(m)) and np.all(se > 0)
    assert np.allclose(m, np.array(ref["per_seed"]).mean(0))
    assert 0.05 < m[0, 0] < 1.0 and 0.05 < m[1, 0] < 1.0                        # S0 object, backdrop


@pytest.mark.parametrize("argv", [["--bogus"], ["--out", "{file}"]])
def test_bad_input_is_one_line_exit_2(argv, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    assert gpu_check.main([a.format(file=f) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("simscatter: error: ")


@pytest.mark.slow
def test_gpu_check_quick_runs_end_to_end(jit, tmp_path, capsys):
    """``python -m simscatter.bench.gpu_check --quick`` on this variant: PASS, its JSON and Markdown,
    and the last line in the stated form."""
    assert gpu_check.main(["--quick", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith(f"gpu-check: {jit.variant}: PASS, full-size capture ")
    r = json.loads((tmp_path / f"gpu_check_{jit.variant}.json").read_text())
    assert r["verdict"] == "PASS" and r["tests"]["counts"]["passed"] == 2
    assert r["capture"]["total_s"] > 0 and r["capture"]["m_samples_per_s"] > 0 and r["capture"]["peak_rss_mib"] > 0
    assert r["region_means"]["max_abs_z"] < gpu_check.Z_MAX and r["second_capture"]["new_kernels"] == []
    assert "| full-size capture 128x107" in (tmp_path / f"gpu_check_{jit.variant}.md").read_text()
