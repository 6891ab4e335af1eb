"""`make bench` keeps working (a tiny run; the real figures live in BENCHMARKS.md)."""
import pytest
import re


@pytest.mark.slow
def test_bench_runs_and_reports_the_split(capsys, variant):
    from simscatter.bench.cli import main
    main(["--width", "16", "--height", "14", "--spp", "4"])
    out = capsys.readouterr().out
    for stage in ("scene_build", "stokes_render", "ground_truth", "write", "naive"):
        assert f"| {stage}" in out
    # the speed-up itself is a timing (BENCHMARKS.md), not a test: it only has to be reported
    assert float(re.search(r"speed-up: \*\*([0-9.]+)x", out).group(1)) > 0


@pytest.mark.slow
def test_integrator_bench_reports_every_integrator(capsys, variant):
    from simscatter.bench.cli import INTEGRATORS, main
    main(["--integrator", "--width", "12", "--height", "10", "--spp", "4", "--doses", "30"])
    out = capsys.readouterr().out
    rows = [l for l in out.splitlines() if l.startswith("| 30 |")]
    assert [r.split("|")[2].strip() for r in rows] == [label for label, _, _ in INTEGRATORS]
    assert float(re.search(r"\| 30 \| volpath \| [0-9.]+ \| [0-9.]+ \| [0-9.]+ \| [0-9.]+ \| [0-9.]+ \| ([0-9.]+)x", out).group(1)) == 1.0
    # four seeds by default: each row also gives the efficiency from each of the two seed pairs
    cells = [[c.strip() for c in r.split("|")[1:-1]] for r in rows]
    assert all(re.fullmatch(r"[0-9.]+x \([0-9.]+, [0-9.]+\)", c[7]) for c in cells), cells
    assert cells[0][7] == "1.00x (1.0, 1.0)"


def test_integrator_bench_needs_two_seeds(capsys):
    from simscatter.bench.cli import main
    assert main(["--integrator", "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simscatter: error: --seeds must be at least 2") and err.count("\n") == 1


def test_rel_noise_recovers_a_known_noise():
    """Renders = 2.0 + Gaussian noise of sigma 0.3 (0.15 relative) in one region, 0.6 in the other."""
    import numpy as np
    from simscatter.bench.cli import _rel_noise
    rng = np.random.default_rng(0)
    mask = np.zeros((60, 80), bool)
    mask[:, :40] = True
    sigma = np.where(mask, 0.3, 0.6)
    imgs = 2.0 + sigma * rng.standard_normal((4, 60, 80))
    assert _rel_noise(imgs, mask) == pytest.approx(0.15, rel=0.03)
    assert _rel_noise(imgs, ~mask) == pytest.approx(0.30, rel=0.03)
    assert _rel_noise(imgs[:2], mask) == pytest.approx(0.15, rel=0.05)


@pytest.mark.slow
def test_object_view_bench_reports_every_stage_and_a_total_that_holds_them(capsys, variant):
    from simscatter.bench.cli import main
    main(["--object-view", "--quick", "--quick-width", "24", "--quick-height", "20"])
    out = capsys.readouterr().out
    rows = dict(re.findall(r"^\| (.+?) \| ([0-9.]+) \|$", out, re.M))
    for stage in ("scene build", "renders (clean + the pass)", "ground truth", "camera model, sidecars, rest"):
        assert stage in rows, out
    write_s = float(re.search(r"\| write \(7 samples; CPU s\) \| ([0-9.]+) \(", out).group(1))
    total_s = float(re.search(r"\| \*\*total \(CPU s\)\*\* \| \*\*([0-9.]+) \(", out).group(1))
    # the stages add up to the total, to the table's rounding (each figure to 0.05 s: the stages, the write, the total)
    assert abs(sum(map(float, rows.values())) + write_s - total_s) <= 0.05 * (len(rows) + 2) + 1e-9


@pytest.mark.slow
def test_calibration_bench_fits_a_hidden_set_and_reports_each_constant(capsys, variant):
    from simscatter.bench.calibration import SETS
    from simscatter.bench.cli import main
    main(["--calibration", "--quick", "--quick-width", "32", "--quick-height", "27"])
    out = capsys.readouterr().out
    rows = re.findall(r"^\| A \| dataset \| (\S+) \| ([0-9.]+) \| ([0-9.]+) \| ([+-][0-9.]+) \| ([0-9.]+) \| (yes|no) \|", out, re.M)
    assert [r[0] for r in rows] == list(SETS["A"])
    for key, hidden, fitted, err, sig, _ in rows:
        assert float(hidden) == SETS["A"][key] and abs(100 * (float(fitted) / float(hidden) - 1) - float(err)) < 0.2
        assert abs(float(err)) < 50 and float(sig) > 0   # a tiny surrogate: near, not within 5%
