"""Variant choice: LLVM when a libLLVM >= 16 exists, else the scalar fallback, announced once."""
import pytest
import os
import subprocess
import sys

import numpy as np
import scipy.io

from simscatter.render.llvm import _major, find_libllvm


def test_llvm_version_parsing():
    assert _major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert _major("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert _major("/usr/lib/libLLVM-17.dylib") == 17


def test_explicit_path_is_checked(monkeypatch, tmp_path):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "libLLVM.so.19.1"))
    path, why = find_libllvm()
    assert path is None and "does not exist" in why
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(old))
    path, why = find_libllvm()
    assert path is None and "LLVM 15" in why


def _cli(args, env_extra):
    env = {k: v for k, v in os.environ.items() if k not in ("SIMSCATTER_VARIANT", "DRJIT_LIBLLVM_PATH")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "simscatter.cli", *args], env=env, capture_output=True,
                          text=True, timeout=600)


def test_no_usable_llvm_falls_back_to_scalar_and_says_so(tmp_path):
    r = _cli(["info"], {"DRJIT_LIBLLVM_PATH": str(tmp_path / "missing.so")})
    assert r.returncode == 0, r.stderr
    assert "scalar_spectral_polarized" in r.stdout
    assert r.stderr.count("warning") == 1 and "scalar" in r.stderr


@pytest.mark.slow
def test_scalar_ground_truth_equals_llvm(tmp_path, variant, quick_scene):
    args = ["render", "--scene", str(quick_scene), "--dose-ml", "0", "--width", "24", "--height", "20", "--spp", "1"]
    r1 = _cli([*args, "--out", str(tmp_path / "s")], {"SIMSCATTER_VARIANT": "scalar_spectral_polarized"})
    assert r1.returncode == 0, r1.stderr
    r2 = _cli([*args, "--out", str(tmp_path / "j")], {})
    assert r2.returncode == 0, r2.stderr
    a = scipy.io.loadmat(tmp_path / "s" / "MuS-Polar3D_Mat" / "Sphere_front_0.mat")
    b = scipy.io.loadmat(tmp_path / "j" / "MuS-Polar3D_Mat" / "Sphere_front_0.mat")
    assert a["mask"].sum() > 50 and np.array_equal(a["mask"], b["mask"])
    assert np.abs(a["I_Normal_gt"].astype(int) - b["I_Normal_gt"]).max() <= 1
