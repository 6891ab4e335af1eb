"""Physics validation (``simscatter validate``): the checks (:mod:`.checks`, numbers) and the report
(:mod:`.report`, Markdown, plots, CSV). See :mod:`.checks` for what is compared with what."""
from .checks import (  # noqa: F401 (the public API of the checks)
    QUICK,
    SINGLE_SCATTER_MAX_DEPTH,
    BeerLambertRow,
    DoseResult,
    RigDoseResult,
    Settings,
    agreement,
    beer_lambert,
    compare_dose,
    compare_rig_dose,
    default_light,
    eq1_frame,
    eq1_rig_frame,
    frame_dop,
    malus_check,
    measure_backdrop,
    panel_scene,
    point_scene,
    rig_kernel,
    rig_lights,
    rig_scene,
    run_checks,
    schechner_karpel_check,
    time_full_frame,
)
from .report import write_report
from ..simulate.rig import line_of_sight, render_mean_se, seeds, sized  # noqa: F401


def run_suite(spec, out_dir, st: Settings = Settings(), log=print, progress=None) -> dict:
    """Run every check, then write the report into ``out_dir`` (:func:`.report.write_report`).
    Returns the checks' numbers (:func:`.checks.run_checks`)."""
    from ..simulate import backend
    info = backend()
    res = run_checks(spec, st, log=log, progress=progress)
    write_report(out_dir, spec, st, res, info)
    return {k: v for k, v in res.items() if k != "light"}
