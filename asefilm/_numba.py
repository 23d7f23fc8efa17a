"""numba flags in one place.

``ASEFILM_NUMBA_CACHE=0`` disables the on-disk cache of compiled kernels.
The number of threads follows numba (``NUMBA_NUM_THREADS``).
"""
import os

import numba

CACHE = os.environ.get("ASEFILM_NUMBA_CACHE", "1") != "0"
#: serial kernels
JIT = dict(nogil=True, cache=CACHE, fastmath=False, error_model="numpy")
#: kernels with prange loops
PJIT = dict(JIT, parallel=True)

njit = numba.njit
prange = numba.prange


def num_threads() -> int:
    """Threads that parallel kernels use."""
    return numba.get_num_threads()


#: below this many agents the serial variant of a kernel is used: launching
#: the thread pool costs tens of microseconds
PARALLEL_MIN = 2000


class Dual:
    """A kernel compiled twice, serial and parallel; calling picks by size.

    ``kernel(n, *args)`` runs the parallel variant when ``n >= PARALLEL_MIN``.
    ``kernel.serial`` and ``kernel.parallel`` are the compiled functions.
    """

    def __init__(self, pyfunc):
        self.py = pyfunc
        self.serial = numba.njit(**JIT)(pyfunc)
        self.parallel = numba.njit(**PJIT)(pyfunc)
        self.__doc__ = pyfunc.__doc__
        self.__name__ = pyfunc.__name__

    def __call__(self, n, *args):
        if n >= PARALLEL_MIN and numba.get_num_threads() > 1:
            return self.parallel(*args)
        return self.serial(*args)


def dual(pyfunc):
    """Decorator form of :class:`Dual`."""
    return Dual(pyfunc)
