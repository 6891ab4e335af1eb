"""``python -m simscatter.bench --learn --quick``: the learning benchmark end to end on tiny frames
(render P, S, T with the project's commands, train six networks, score them), its four lines, and
its resume."""
import json
import re
import subprocess
import sys

import pytest

LINES = [
    r"learn descatter: raw \d+\.\d\d dB / \d\.\d{3}, dcp \d+\.\d\d / \d\.\d{3}, unet \d+\.\d\d / \d\.\d{3} on 2 held-out objects",
    r"learn normals: sfp \d+\.\d deg, unet \d+\.\d deg on 2 held-out objects",
    r"learn pretrain: scratch \d+\.\d deg / \d+\.\d\d dB, pretrained \d+\.\d deg / \d+\.\d\d dB",
    r"learn preset: dataset-test \d+\.\d\d dB / \d+\.\d deg, converged-test \d+\.\d\d dB / \d+\.\d deg",
]


@pytest.mark.slow
def test_the_quick_learning_benchmark_prints_its_four_lines_and_resumes(tmp_path, variant):
    out = tmp_path / "learn"
    cmd = [sys.executable, "-m", "simscatter.bench", "--learn", "--quick", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    tail = r.stdout.strip().splitlines()[-4:]
    for pattern, line in zip(LINES, tail):
        assert re.fullmatch(pattern, line), (pattern, line)
    summary = json.loads((out / "summary.json").read_text())
    weights = sorted(p.name for p in (out / "weights").glob("*.pt"))
    assert weights == sorted(f"{t}_{k}.pt" for t in ("descatter", "normals") for k in ("finetuned", "pretrained", "scratch"))
    # no held-out object is in a training set
    def objects(d):
        return {p.stem.rsplit("_", 2)[0] for p in (out / "data" / d / "MuS-Polar3D_Mat").glob("*.mat")}
    test = objects("test")
    assert test and not test & (objects("small") | {o.rstrip("0123456789") for o in objects("pretrain")})
    assert test == objects("test_crops") == objects("test_crops_converged")
    # rerun: every step is found done (the sweeps resume, the training resumes from finished checkpoints)
    r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert r2.stdout.strip().splitlines()[-4:] == tail
    assert json.loads((out / "summary.json").read_text())["lines"] == summary["lines"]
