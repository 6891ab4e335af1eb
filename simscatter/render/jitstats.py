"""Dr.Jit's own counters, for the GPU check and the no-recompile tests: launches and compiles,
the JIT kernels a block launched (kernel history), and the peak memory of the JIT backend."""
from __future__ import annotations

import contextlib


def launch_stats() -> tuple[int, int, int]:
    """(kernel launches, kernels loaded from the disk cache, kernels compiled) since start-up."""
    import drjit as dr
    a = dr.detail.launch_stats()
    return int(a[0]), int(a[1]), int(a[2])


@contextlib.contextmanager
def jit_kernels(out: list):
    """Append to ``out`` (hash, operation count) of every JIT kernel the block launches."""
    import drjit as dr
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    try:
        yield out
        out += [(e["hash"], int(e["operation_count"])) for e in dr.kernel_history() if e["type"] == dr.KernelType.JIT]
    finally:
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, was)


def reset_peak_memory() -> None:
    import drjit as dr
    dr.detail.malloc_clear_statistics()


def peak_memory_mib(variant: str) -> tuple[float, str]:
    """(peak memory of the variant's JIT backend since :func:`reset_peak_memory` [MiB], "GPU" or "host")."""
    import drjit as dr
    backend = dr.JitBackend.CUDA if variant.startswith("cuda") else dr.JitBackend.LLVM
    return dr.detail.malloc_watermark(backend) / 2 ** 20, "GPU" if backend == dr.JitBackend.CUDA else "host"
