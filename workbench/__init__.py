"""Tracked-Vehicle Stability Workbench: log, simulate, analyse and learn stable obstacle avoidance.

Importing it pins the math kernels numpy and torch pick by the CPU to the AVX2 level (x86-64-v3),
before either is loaded: their AVX-512 kernels (sin, cos, exp, matrix products) differ from the
AVX2 ones in the last bits, a simulated run's contacts amplify that into another run, and the
results of ``docs/results/`` would then depend on the machine (docs/decisions.md 43). Set
``WORKBENCH_NATIVE_SIMD=1`` (or ``NPY_DISABLE_CPU_FEATURES`` yourself) to keep the CPU's own.

On glibc it also keeps up to ``KEEP_FREED_BYTES`` of freed memory at the top of each heap for the
next allocation instead of handing it back at once (``mallopt(M_TOP_PAD)``): a long log goes
through chunk-sized buffers that are freed and allocated again thousands of times, and each
fresh page costs a page fault (1.7 M of them in an hour's ingest, 250 K with it). It holds the
threads to ``ARENAS`` heaps (``M_ARENA_MAX``), each of which would keep that much and its own
fragments (a ROS 1 bag's hour: 1,013 MB peak with a heap per thread, 962 MB with two;
docs/decisions.md 42). ``MALLOC_TOP_PAD_`` or ``MALLOC_ARENA_MAX`` in the environment are left
to glibc.
"""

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

KEEP_FREED_BYTES = 16 << 20  # measured: 32 MiB was no faster and added 30-60 MB to a stage's peak
ARENAS = 2
M_TOP_PAD, M_ARENA_MAX = -2, -8  # glibc's malloc.h


def _keep_freed_memory() -> bool:
    """``mallopt`` of ``KEEP_FREED_BYTES`` and ``ARENAS`` where the C library is glibc (True
    when both hold: set here, or left to the environment's)."""
    if not _sys.platform.startswith("linux"):
        return False
    import ctypes  # noqa: PLC0415

    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):  # musl and others: their allocators differ
            return False
        pad = "MALLOC_TOP_PAD_" in _os.environ or bool(libc.mallopt(M_TOP_PAD, KEEP_FREED_BYTES))
        arenas = "MALLOC_ARENA_MAX" in _os.environ or bool(libc.mallopt(M_ARENA_MAX, ARENAS))
        return pad and arenas
    except (OSError, AttributeError):
        return False


_keep_freed_memory()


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
