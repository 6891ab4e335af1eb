"""Progress lines go to their stream only; the sample's bytes do not depend on them."""
import io

import pytest

from simscatter.progress import Progress


def test_progress_eta_is_mean_step_time_times_steps_left(monkeypatch):
    clock = iter([0.0, 10.0, 10.0, 30.0, 30.0])
    monkeypatch.setattr("simscatter.progress.time.perf_counter", lambda: next(clock))
    out = io.StringIO()
    p = Progress("validate", total=4, after_s=0.0, stream=out)
    p.step("Eq. 1 at 10 ml")   # 10 s for 1 step: 3 left -> 30 s
    p.step("Eq. 1 at 20 ml")   # 30 s for 2 steps: 2 left -> 30 s
    lines = out.getvalue().splitlines()
    assert lines == ["simscatter: validate: Eq. 1 at 10 ml (1/4), elapsed 0:00:10, ETA 0:00:30",
                     "simscatter: validate: Eq. 1 at 20 ml (2/4), elapsed 0:00:30, ETA 0:00:30"]


def test_short_runs_stay_quiet():
    out = io.StringIO()
    Progress("render", after_s=60.0, stream=out).note("rendering")
    assert out.getvalue() == ""


def test_capture_reports_its_stages_and_the_bytes_do_not_change(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    from simscatter.writers.mus_polar3d import mat_bytes, sidecar_bytes
    spec = quick_spec.with_overrides({"render.width_px": 24, "render.height_px": 20, "render.spp": 4})
    mat = load_material(spec.object.material)
    out = io.StringIO()
    a, _ = capture(spec, mat, "front", 30.0, k=1, seed=5, progress=Progress("render", after_s=0.0, stream=out))
    b, _ = capture(spec, mat, "front", 30.0, k=1, seed=5)
    text = out.getvalue()
    assert "clean-water reference" in text and "30 ml sample" in text and "ground truth" in text and "ETA" in text
    assert mat_bytes(a) == mat_bytes(b) and sidecar_bytes(a) == sidecar_bytes(b)


def test_a_render_after_its_clean_capture_gets_an_eta_from_that_capture(variant, quick_spec):
    """``render`` and sweeps make the clean capture first and pass it on: the turbid render's ETA is
    scaled from that capture's render time (it read ~0 s, from a clean render it never made)."""
    from simscatter.capture import capture, series_samples
    from simscatter.materials import load_material
    spec = quick_spec.with_overrides({"render.width_px": 24, "render.height_px": 20, "render.spp": 4})
    mat = load_material(spec.object.material)
    ref, _ = capture(spec, mat, "front", 0.0, k=0, seed=5)

    class Notes:
        def __init__(self):
            self.seen = []

        def note(self, text, eta_s=None):
            self.seen.append((text, eta_s))
    notes = Notes()
    list(series_samples(spec, mat, "front", [30.0], ks=[3], seed=5, label=None, clean=ref, progress=notes))
    eta = [e for text, e in notes.seen if text.startswith("rendering the 30 ml sample")]
    assert eta == [pytest.approx(3.0 * ref.timings_s["stokes_render"])] and eta[0] > 0
