"""Tracked-Vehicle Stability Workbench: log, simulate, analyse and learn stable obstacle avoidance.

Importing it pins the math kernels numpy and torch pick by the CPU to the AVX2 level (x86-64-v3),
before either is loaded: their AVX-512 kernels (sin, cos, exp, matrix products) differ from the
AVX2 ones in the last bits, a simulated run's contacts amplify that into another run, and the
results of ``docs/results/`` would then depend on the machine (docs/decisions.md 43). Set
``WORKBENCH_NATIVE_SIMD=1`` (or ``NPY_DISABLE_CPU_FEATURES`` yourself) to keep the CPU's own.

``keep_freed_memory`` tunes glibc's allocator for a long log's buffers (``workbench ingest``
calls it; docs/decisions.md 42).
"""

import ctypes as _ctypes
import os as _os
import sys as _sys

__version__ = "0.1.0"

NATIVE_SIMD_ENV = "WORKBENCH_NATIVE_SIMD"
SIMD_PIN = {
    # numpy's dispatch targets above x86-64-v3: numpy >= 2.4's names, then the older ones
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL "
    "AVX512_KNL AVX512_KNM",
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's own kernels
    "MKL_CBWR": "AVX2",  # MKL's matrix products: the AVX2 code path on every CPU that has it
    "DNNL_MAX_CPU_ISA": "AVX2",  # oneDNN (torch's recurrent and convolution kernels)
}
if not _os.environ.get(NATIVE_SIMD_ENV):
    for _key, _value in SIMD_PIN.items():
        _os.environ.setdefault(_key, _value)

KEEP_FREED_BYTES = 16 << 20  # measured: 32 and 64 MiB were not clearly faster and raised peaks
MMAP_BYTES = 2 << 20  # blocks up to this size come from the heaps (a chunk; 8 MiB: a bag 20-30 MB higher)
ARENAS = 2
M_TOP_PAD, M_MMAP_THRESHOLD, M_ARENA_MAX = -2, -3, -8  # glibc's malloc.h


def keep_freed_memory() -> bool:
    """Tune glibc's allocator for a long log (True when it took; False elsewhere, or when the
    environment sets any ``MALLOC_`` tunable, which is then left to glibc).

    A long log goes through chunk-sized buffers that are freed and allocated again thousands of
    times, and glibc hands a freed block at the top of a heap back to the kernel at once: each
    is a fresh page fault next time (1.7 M of them in an hour's ingest). This keeps
    ``KEEP_FREED_BYTES`` at the top of each heap (``M_TOP_PAD``). Setting it stops glibc from
    raising its mmap threshold as it sees big blocks freed, so the threshold is set too
    (``M_MMAP_THRESHOLD``: a decompressed chunk comes from a heap, not a fresh mapping), and
    the threads share ``ARENAS`` heaps (``M_ARENA_MAX``), each of which would keep its own pad
    and fragments. Process-wide: the ingest command calls it, not the import.
    """
    if not _sys.platform.startswith("linux") or any(k.startswith("MALLOC_") for k in _os.environ):
        return False
    try:
        libc = _ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):  # musl and others: their allocators differ
            return False
        settings = ((M_TOP_PAD, KEEP_FREED_BYTES), (M_MMAP_THRESHOLD, MMAP_BYTES), (M_ARENA_MAX, ARENAS))
        return all(bool(libc.mallopt(key, value)) for key, value in settings)
    except (OSError, AttributeError):
        return False


def simd_pinned() -> bool:
    """Whether numpy runs with the kernels of the pin (False where numpy was loaded before this
    package, or ``WORKBENCH_NATIVE_SIMD`` is set, on a CPU with AVX-512)."""
    if "numpy" not in _sys.modules:
        return not _os.environ.get(NATIVE_SIMD_ENV)
    try:
        from numpy._core._multiarray_umath import __cpu_features__  # noqa: PLC0415
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[no-redef]  # noqa: PLC0415
    # the dispatch targets the pin turns off (numpy >= 2.4: X86_V4 and on; before: AVX512_SKX and on)
    return not any(__cpu_features__.get(k) for k in ("X86_V4", "AVX512_SKX", "AVX512_ICL", "AVX512_SPR"))
