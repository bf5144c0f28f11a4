"""The one njit policy of the package.

cache=True so compiled kernels survive between processes (first calls compile for seconds);
fastmath=False because force balance to 1e-10 and bit-exact reruns matter more than speed.
"""
import numba

njit = numba.njit(cache=True, nogil=True, fastmath=False)


def njit_parallel(fn):
    """For order-independent loops only (results must not depend on the thread count)."""
    return numba.njit(cache=True, nogil=True, fastmath=False, parallel=True)(fn)

#: For small helpers called from hot kernel loops: inlined at numba's IR level, so no call (and,
#: as far as numba's pruning finds, no reference counting of the array arguments per call).
njit_inline = numba.njit(cache=True, nogil=True, fastmath=False, inline="always")

#: For the inner loop of a kernel that only reads and writes arrays it is given (no allocation):
#: compiled without reference counting, so the arrays handed to the helpers inlined into the loop
#: cost nothing per call (numba's pruning of those counts gives up on large helpers); inlined into
#: its caller by LLVM, where the arrays' allocations tell the optimiser that they do not overlap.
njit_no_refcount = numba.njit(cache=True, nogil=True, fastmath=False, _nrt=False, forceinline=True)
