"""``simscatter export``: a dataset folder as the tree each of the authors' training repositories reads.

The configs of the four public repositories by the MuS-Polar3D authors open their split lists and
``.mat`` files at fixed paths relative to the working directory (their ``config.py`` /
``config_U2.py``, the ``MyDataset(csv_file=..., root_dir=...)`` calls):

=================  ===========================================================  ===========================
``--for``          split lists                                                   ``.mat`` folder
=================  ===========================================================  ===========================
mus-polar3d        ``Underwater Dataset/{all,train,val,test}_list_withoutcleanwater.csv``  ``Underwater Dataset/Baseline_Data/``
my-net             same                                                          same
ud-sfpnet          same                                                          same
mamba-sfp          ``Dataset/{all,train,val,test}_list.csv``                      ``Dataset/Baseline_Data/``
=================  ===========================================================  ===========================

Export writes that tree under ``--out`` (typically the user's clone of the repository, whose own
lists it replaces): the split lists and one entry per listed ``.mat``, each a symbolic link to the
dataset's file (a hard link where symbolic links fail, a copy where both fail). Everything is checked
before anything is written; an existing regular file in the ``.mat`` folder (a real download) is
never replaced; links left by an earlier export that the new lists do not name are removed.
"""
from __future__ import annotations

import csv
import io
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from ._atomic import atomic_write
from .config import SpecError
from .writers.mus_polar3d import TRAINING_CROP_PX as CROP_PX

MAT_DIR = "MuS-Polar3D_Mat"
SPLITS = ("all", "train", "val", "test")
SOURCE_LIST = "{}_list_withoutcleanwater.csv"  # what sweep and pretrain write at the dataset's root


@dataclass(frozen=True)
class Target:
    repo: str          # github owner/name
    folder: str        # under --out
    list_name: str     # split-list file name pattern
    mat_folder: str    # under folder


TARGETS = {
    "mus-polar3d": Target("WangPuyun/MuS-Polar3D", "Underwater Dataset", "{}_list_withoutcleanwater.csv", "Baseline_Data"),
    "my-net": Target("WangPuyun/My-net", "Underwater Dataset", "{}_list_withoutcleanwater.csv", "Baseline_Data"),
    "ud-sfpnet": Target("WangPuyun/UD-SfPNet", "Underwater Dataset", "{}_list_withoutcleanwater.csv", "Baseline_Data"),
    "mamba-sfp": Target("WangPuyun/Mamba-SfP", "Dataset", "{}_list.csv", "Baseline_Data"),
}


@dataclass
class ExportResult:
    lists: dict          # split -> path written
    mat_count: int
    link_kind: str       # "symlink", "hardlink" or "copy" (the first entry's; all use the same when they can)
    removed: int         # stale links of an earlier export removed
    generated_lists: bool
    warnings: list = None  # what will make the repository's training fail (empty lists, small images)


def _read_list(p: Path) -> list[str]:
    try:
        rows = list(csv.reader(io.StringIO(p.read_text())))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SpecError(f"{p}: not a readable split list ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != ["name"]:
        raise SpecError(f"{p}: a split list needs the header 'name'")
    return [r[0].strip() for r in rows[1:] if r and r[0].strip()]


def _csv(names: list[str]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name"])
    w.writerows([n] for n in names)
    return buf.getvalue().encode()


def _link(src: Path, dst: Path) -> str:
    """Make ``dst`` point at ``src`` (atomically replacing an earlier link); returns how."""
    tmp = dst.with_name(f".tmp-{dst.name}-{os.getpid()}")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    kind = "symlink"
    try:
        os.symlink(src, tmp)
    except OSError:
        try:
            os.link(src, tmp)
            kind = "hardlink"
        except OSError:
            shutil.copyfile(src, tmp)
            kind = "copy"
    os.replace(tmp, dst)
    return kind


def export(dataset_dir: str | Path, target: str, out_dir: str | Path) -> ExportResult:
    if target not in TARGETS:
        raise SpecError(f"--for {target!r}: choose one of {', '.join(TARGETS)}")
    t = TARGETS[target]
    ds = Path(dataset_dir)
    mats = ds / MAT_DIR
    if not mats.is_dir():
        raise SpecError(f"--dataset {ds}: no {MAT_DIR}/ folder (expected the MuS-Polar3D layout)")
    # the lists: the dataset's own, or (a folder from `render`) every k >= 1 sample in each split
    lists, generated = {}, False
    present = [ds / SOURCE_LIST.format(s) for s in SPLITS]
    if any(p.is_file() for p in present):
        missing = [p.name for p in present if not p.is_file()]
        if missing:
            raise SpecError(f"--dataset {ds}: split list(s) {', '.join(missing)} missing")
        lists = {s: _read_list(p) for s, p in zip(SPLITS, present)}
    else:
        from .descatter.evaluate import sample_paths
        names = [f"{p.stem}.mat" for p in sample_paths(ds)]
        lists = {s: names for s in SPLITS}
        generated = True
    wanted = sorted({n for names in lists.values() for n in names})
    for n in wanted:
        if Path(n).name != n or not n.endswith(".mat"):
            raise SpecError(f"--dataset {ds}: list row {n!r} is not a file name <name>.mat")
        if not (mats / n).is_file():
            raise SpecError(f"--dataset {ds}: the lists name {n}, which is not in {MAT_DIR}/")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out} exists and is not a folder")
    folder, mat_out = out / t.folder, out / t.folder / t.mat_folder
    for p in (folder, mat_out):
        if p.exists() and not p.is_dir():
            raise SpecError(f"--out: {p} exists and is not a folder")
    if mat_out.is_dir():
        for n in wanted:
            q = mat_out / n
            if q.exists() and not q.is_symlink() and not _same_file(q, mats / n):
                raise SpecError(f"--out: {q} is a regular file (real data?); refusing to replace it")
    # write
    mat_out.mkdir(parents=True, exist_ok=True)
    kinds = set()
    for n in wanted:
        kinds.add(_link((mats / n).resolve(), mat_out / n))
    keep = set(wanted)
    removed = 0
    for q in mat_out.iterdir():
        if q.is_symlink() and q.name not in keep and q.suffix == ".mat":
            q.unlink()
            removed += 1
    written = {}
    for s in SPLITS:
        written[s] = atomic_write(folder / t.list_name.format(s), _csv(lists[s]))
    kind = "symlink" if kinds == {"symlink"} else ", ".join(sorted(kinds)) or "none"
    return ExportResult(written, len(wanted), kind, removed, generated, _warnings(lists, mats, wanted))




def _warnings(lists: dict, mats: Path, wanted: list) -> list:
    """Empty split lists, and images smaller than the authors' crops (read from the first .mat's header)."""
    import scipy.io
    out = [f"the {s} list is empty: that repository's training reads it (split the objects, e.g. sweep --split 8:1:1 "
           "with enough objects, or give objects.csv a split column)" for s in SPLITS[1:] if not lists[s]]
    if wanted:
        try:
            shape = next((sh for name, sh, _ in scipy.io.whosmat(mats / wanted[0]) if name == "images"), None)
        except Exception:  # noqa: BLE001 - an unreadable file is for the loader to report
            shape = None
        if shape and min(shape[:2]) < CROP_PX:
            out.append(f"images are {shape[1]}x{shape[0]} px ({wanted[0]}), smaller than the {CROP_PX} px crops "
                       "the authors' training takes; render at least that size (--width/--height)")
    return out


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
