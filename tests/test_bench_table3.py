"""``python -m simscatter.bench --table3-sensitivity``: its quick run prints the table with the
baseline, the setting moved and the paper's row, all numbers finite; a parameter it does not know is
bad input (one line, exit 2, nothing written)."""
import math
import re
import subprocess
import sys

import pytest

CMD = [sys.executable, "-m", "simscatter.bench", "--table3-sensitivity"]


def _table(out: str) -> dict:
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 7 and not cells[0].startswith(("setting", "---")):
            rows[cells[0]] = [float(c) for c in cells[1:]]
    return rows


@pytest.mark.slow
def test_the_quick_sensitivity_prints_its_rows_with_finite_numbers(tmp_path, variant):
    out = tmp_path / "t3s"
    r = subprocess.run(CMD + ["--quick", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = _table(r.stdout)
    labels = list(rows)
    assert len(labels) == 3, labels
    assert labels[0].startswith("baseline (") and labels[1] == "backdrop.reflectance = 0.04"
    assert labels[2].startswith("paper")
    assert rows[labels[2]] == [15.48, 0.5248, 5.92, 0.3293, -3.23, -0.0962]
    assert all(math.isfinite(v) for vals in rows.values() for v in vals)
    assert 0 < rows[labels[0]][1] <= 1
    assert re.search(r"^DCP and Retinex margins both within 1 dB of the paper's: ", r.stdout, re.M)
    assert (out / "table3_sensitivity.md").read_text() in r.stdout
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["backdrop-0.04", "baseline"]


def test_an_unknown_parameter_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "t3s"
    r = subprocess.run(CMD + ["--quick", "--sensitivity-params", "backdrop,albedo", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith("simscatter: error: --sensitivity-params: unknown parameter 'albedo' (parameters: ")
    assert r.stderr.count("\n") == 1 and r.stdout == ""
    assert not out.exists()


@pytest.mark.parametrize("frame", ["1224", "12x10", "axb"])
def test_a_malformed_frame_is_one_line_and_exit_2(tmp_path, frame):
    out = tmp_path / "t3s"
    r = subprocess.run(CMD + ["--quick", "--sensitivity-frame", frame, "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr == f"simscatter: error: --sensitivity-frame: '{frame}' is not WxH in pixels, each at least 16 (e.g. 1224x1024)\n"
    assert r.stdout == "" and not out.exists()


def test_a_frame_sets_every_setting_and_drops_the_frame_parameter():
    from simscatter.bench.table3_sensitivity import FULL, frame_run
    run = frame_run("640X536", FULL)
    assert (run.width_px, run.height_px) == (640, 536)
    assert [p[0] for p in run.params] == [p[0] for p in FULL.params if p[0] != "frame"]
    assert frame_run(None, FULL) is FULL


def test_match_raw_finds_the_concentration_of_the_target_raw_psnr(tmp_path, monkeypatch):
    """Secant steps in ln(concentration_scale) on a made-up raw PSNR curve (no rendering): the scale
    whose raw PSNR is the target within MATCH_TOL_DB, and the margins scored there."""
    from simscatter.bench import table3_sensitivity as t
    true_scale = 0.031

    def raw_db(scale):  # steeper than the starting slope, and curved
        return 15.48 - 11.0 * math.log(scale / true_scale) + 0.8 * math.log(scale / true_scale) ** 2

    swept = []
    monkeypatch.setattr(t, "sweep", lambda folder, ovr: swept.append((folder.name, ovr["medium.concentration_scale"])))
    monkeypatch.setattr(t, "score", lambda folder: {"identity": (raw_db(float(folder.name.split("~cs")[1])), 0.5),
                                                    "dcp": (21.0, 0.8), "retinex": (12.0, 0.4)})
    scale, m, n = t.match_raw(tmp_path, "baseline", {"object.size_m": 0.12}, 0.04, raw_db(0.04), 15.48)
    assert abs(m["raw_psnr_db"] - 15.48) <= t.MATCH_TOL_DB and n == len(swept) <= t.MATCH_SWEEPS
    assert scale == pytest.approx(true_scale, rel=0.02)
    assert m["dcp_margin_db"] == pytest.approx(21.0 - m["raw_psnr_db"])
    assert all(name == f"baseline~cs{s:g}" for name, s in swept)
