"""One object-view, rendered: what ``simscatter render`` and every sweep and pretraining job do.

:func:`render_object_view` runs the stages in this order and yields each sample as it is ready:

1. the crop's window, when the object-view renders a window of its frame (:mod:`simscatter.simulate.crop`);
2. the clean (k = 0) capture: every dose reuses its images (``CleanWater``), ground truth and gain;
3. the turbid doses, in the passes that render them from one set of paths (:func:`capture.passes`),
   each sample yielded as soon as it is denoised and developed (:func:`capture.series_samples`);
4. per sample, the renderer-separated diffuse / specular images (``separate``) and the oracle's
   truth maps (``truth``, turbid samples), both rendered as the sample was (seed, spp, denoiser).

Writing is the caller's: ``render`` writes all samples at once (a turbid sample never lands without
its clean reference), a sweep job writes each on a thread while the next is made, and records it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

from .capture import Capture, capture, object_name, passes, series_samples


@dataclass(frozen=True)
class Dose:
    """A turbid sample of the object-view: its name index k, dose [ml] and render seed."""
    k: int
    dose_ml: float
    seed: int


@dataclass
class Rendered:
    """One sample of the object-view: its capture, or why it failed; its truth maps (``truth``)."""
    k: int
    capture: Capture | None = None
    error: BaseException | None = None
    truth: object = None        # simscatter.writers.truth.TruthMaps


def place(spec, material, view: str, label: str | None, crop, seed: int):
    """(spec, placement): the spec with its crop's window placed (``render.crop_px``), and how it was
    placed (the sidecar's ``crop.placement``); the spec unchanged without ``crop`` (width, height)."""
    if not crop:
        return spec, None
    from .simulate import Shot
    from .simulate.crop import place_window
    shot = Shot(spec, material, view)
    key = f"{object_name(label or shot.placed.label)}_{view}"
    win = place_window(shot, crop, seed, key)
    return spec.with_overrides({"render.crop_px": win.crop_px}), win.to_dict()


def render_object_view(spec, material, view: str, *, label: str | None, clean_seed: int, doses: list[Dose],
                       doses_per_pass: int = 0, crop=None, placement: dict | None = None, separate: bool = False,
                       truth: bool = False, skip=frozenset(), progress=None) -> Iterator[Rendered]:
    """The object-view's samples in render order (module docstring): k = 0 first, then each pass's.
    ``crop`` (width, height): place a window first (:func:`place`); or ``spec`` has one already
    (``render.crop_px``) and ``placement`` says how it was placed. A pass whose every k is in
    ``skip`` is not rendered (it renders whole: its bytes depend on its doses), the clean capture
    always is. Raises, before yielding, when the window or the clean capture fails (no sample can be
    made); a failing pass yields its samples with the error."""
    if crop:
        spec, placement = place(spec, material, view, label, crop, clean_seed)
    ref, _ = capture(spec, material, view, 0.0, k=0, seed=clean_seed, label=label, progress=progress,
                     crop_placement=placement)
    yield _derived(Rendered(0, ref), spec, material, view, separate, False, progress) if 0 not in skip \
        else Rendered(0, ref)
    by_dose = {d.dose_ml: d for d in doses}
    try:
        groups = passes(spec, list(by_dose), doses_per_pass)
    except Exception as exc:  # noqa: BLE001 - every turbid sample fails with it
        for d in doses:
            yield Rendered(d.k, error=exc)
        return
    for group in groups:
        members = [by_dose[x] for x in group]
        if all(d.k in skip for d in members):
            continue
        todo = list(members)
        try:   # each sample as it is finished: the caller writes it while the next is made
            for cap in series_samples(spec, material, view, group, ks=[d.k for d in members], seed=members[0].seed,
                                      label=label, clean=ref, progress=progress, crop_placement=placement):
                d = todo.pop(0)
                if d.k not in skip:
                    yield _derived(Rendered(d.k, cap), spec, material, view, separate, truth, progress)
        except Exception as exc:  # noqa: BLE001 - the pass's remaining samples fail, the other passes go on
            for d in todo:
                yield Rendered(d.k, error=exc)


def _derived(item: Rendered, spec, material, view, separate: bool, truth: bool, progress) -> Rendered:
    """Stage 4 on one sample: its separation and its truth maps, or the error they raised."""
    cap = item.capture
    try:
        if separate:
            from .separation import add_separation
            if progress is not None:
                progress.note(f"rendering the diffuse/specular split of {cap.name}")
            add_separation(cap, spec, material, view)
        if truth and item.k > 0:   # the oracle's t, t_object and B: three more renders
            from .simulate.truth import compute_truth
            m = cap.metadata
            item.truth = compute_truth(spec, material, view, m["dose_ml"], seed=m["seed"], spp=m["spp"],
                                       gain=m["sensor"]["gain_per_radiance"])
            from .writers import sidecar
            from .writers.truth import TRUTH_DIR
            sidecar.add(m, "truth", {"file": f"{TRUTH_DIR}/{cap.name}.npz", "module": "simscatter/simulate/truth.py",
                                     "rendered_as": sidecar.rendered_as(m["seed"], m["spp"], spec.render)})
    except Exception as exc:  # noqa: BLE001 - this sample fails, not the object-view
        item.error = exc
    return item
