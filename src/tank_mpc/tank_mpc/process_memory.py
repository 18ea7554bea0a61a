"""The MPC process's allocator: solver workspaces freed per solve stay in the process.

For a process's ``main`` to call (the MPC node does), never for a library (tank_mpc.qp).
"""
from __future__ import annotations

import ctypes
import sys


_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_malloc_tuned = False


def keep_freed_solver_memory() -> bool:
    """Keep memory that the solver frees in the process instead of returning it to the OS.

    CasADi's hpipm interface allocates the solver's workspace (megabytes for N = 360) on
    every call and frees it on return. Were glibc to hand such blocks back to the kernel
    (blocks above its mmap threshold, a heap top above its trim threshold), every call would
    page-fault them in again. glibc adapts both thresholds to the blocks it sees freed, and in
    the processes measured here that already kept the workspace (about one minor page fault
    per solve with or without this call, in a plain process and in an rclpy node's); setting
    them (``mallopt``: mmap 32 MB, glibc's maximum on 64 bit; trim 512 MB) makes it so
    whatever else the process allocates. Process-wide and idempotent, hence for a process's
    ``main`` to call (the MPC node does), never for a library; a no-op (returns False)
    without glibc.
    """
    global _malloc_tuned
    if _malloc_tuned:
        return True
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, 32 * 1024 * 1024) == 1    # glibc's maximum on 64 bit
    ok = mallopt(_M_TRIM_THRESHOLD, 512 * 1024 * 1024) == 1 and ok
    _malloc_tuned = ok
    return ok
