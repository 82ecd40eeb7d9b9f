"""glibc malloc settings for XLA:CPU, applied by ``python -m dreamjax`` at start-up.

XLA:CPU allocates a step's large intermediates afresh on every call. With glibc's
defaults a block above the mmap threshold (at most 32 MiB), or one too big for a
thread's own arena, is mapped from the OS and unmapped when freed, so the next call
page-faults all of it in again, 4 KiB at a time. Measured on this project's 2-core
box: a 64 MiB elementwise op faulted its 16,384 pages on every call and took 31-40 ms
against 13 ms with :func:`keep_freed_memory`; the training step of the paper's model
(batch 64) took 565-662 ms against 483-552 ms (six means of five steps each, from
alternating processes). ``python -m dreamjax bench train-model`` measures both.

:func:`keep_freed_memory` makes every thread use the main heap, never map a block on
its own and keep up to 1 GiB of freed memory for reuse. It must run before JAX starts
its threads (a thread keeps the arena it was given). ``DREAMJAX_MALLOC=system`` leaves
glibc's defaults.
"""

from __future__ import annotations

import ctypes
import os
import platform

OPT_OUT = "DREAMJAX_MALLOC"
# mallopt parameters of glibc's <malloc.h>
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX, M_ARENA_MAX = -1, -2, -4, -8
SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, 1 << 30), (M_TOP_PAD, 1 << 28))
applied = False  # whether this process runs with the settings


def keep_freed_memory() -> bool:
    """Apply :data:`SETTINGS` with ``mallopt``; True if applied, False where the C library
    is not glibc or ``DREAMJAX_MALLOC=system`` is set."""
    if os.environ.get(OPT_OUT, "").lower() == "system" or platform.libc_ver()[0] != "glibc":
        return False
    global applied
    mallopt = ctypes.CDLL(None).mallopt
    applied = all([mallopt(param, value) == 1 for param, value in SETTINGS])
    return applied
