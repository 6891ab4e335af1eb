"""Choose and activate the Mitsuba variant once per process.

Order: ``SIMSCATTER_VARIANT`` if set; else CUDA when a GPU is usable; else LLVM when a libLLVM >= 16
exists (Dr.Jit is pointed at it through ``DRJIT_LIBLLVM_PATH`` *before* drjit is imported); else the
scalar polarized-spectral variant, announced once on stderr because it is several times slower.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import sys

from .llvm import find_libllvm

CUDA_VARIANT = "cuda_ad_spectral_polarized"
LLVM_VARIANT = "llvm_ad_spectral_polarized"
SCALAR_VARIANT = "scalar_spectral_polarized"


@dataclasses.dataclass(frozen=True)
class VariantInfo:
    variant: str
    reason: str
    libllvm: str | None
    libllvm_reason: str
    mitsuba_version: str
    drjit_version: str
    threads: int

    @property
    def is_jit(self) -> bool:
        return not self.variant.startswith("scalar")


_INFO: VariantInfo | None = None


def _cuda_usable(dr) -> bool:
    if not (os.path.exists("/dev/nvidia0") or os.path.exists("/dev/nvidiactl")):
        return False  # avoid probing the CUDA driver on machines without a GPU
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


def setup() -> VariantInfo:
    """Activate the variant (idempotent) and return what was chosen and why."""
    global _INFO
    if _INFO is not None:
        return _INFO
    libllvm, llvm_reason = find_libllvm()
    if libllvm and "DRJIT_LIBLLVM_PATH" not in os.environ:
        os.environ["DRJIT_LIBLLVM_PATH"] = libllvm
    import drjit as dr
    import mitsuba as mi

    requested = os.environ.get("SIMSCATTER_VARIANT")
    if requested:
        if requested not in mi.variants():
            raise RuntimeError(f"SIMSCATTER_VARIANT={requested} is not one of {', '.join(mi.variants())}")
        variant, reason = requested, "requested by SIMSCATTER_VARIANT"
    elif _cuda_usable(dr):
        variant, reason = CUDA_VARIANT, "a CUDA GPU is usable"
    elif libllvm and dr.has_backend(dr.JitBackend.LLVM):
        variant, reason = LLVM_VARIANT, f"no CUDA GPU; LLVM backend with {libllvm}"
    else:
        variant = SCALAR_VARIANT
        reason = f"no CUDA GPU and no usable LLVM ({llvm_reason}): scalar fallback, several times slower"
        print(f"simscatter: warning: {reason}. Install libllvm19 (apt-get install libllvm19) for speed.",
              file=sys.stderr)
    mi.set_variant(variant)
    _INFO = VariantInfo(variant=variant, reason=reason, libllvm=libllvm if "llvm" in variant else None,
                        libllvm_reason=llvm_reason, mitsuba_version=mi.__version__,
                        drjit_version=dr.__version__, threads=int(dr.thread_count()))
    return _INFO


def set_threads(threads: int | None) -> None:
    """Dr.Jit's thread pool size in this process (None: leave Dr.Jit's default, all cores)."""
    if threads:
        setup()
        import drjit
        if drjit.thread_count() != threads:
            drjit.set_thread_count(int(threads))


def register_plugin(kind: str, name: str, cls) -> None:
    """Register the Python plugin class ``cls`` as Mitsuba's ``kind`` plugin ("phase", "integrator")
    called ``name`` with the active variant, once per (variant, kind, name, class)."""
    import mitsuba as mi
    _register(mi.variant(), kind, name, cls)


@functools.cache
def _register(variant: str, kind: str, name: str, cls) -> None:
    import mitsuba as mi
    getattr(mi, f"register_{kind}")(name, lambda props: cls(props))
