"""Keep BLAS single-threaded while the DP runs its many small matrix products.

The backup of one stage is a few hundred ``25 x 25``-sized products.  BLAS
threads do not pay at that size (each product waits for every thread at its
barrier, and on a loaded machine for a busy core), so the solvers
and the controller run inside :func:`single_threaded_blas`, which limits the
BLAS thread pools of this process to one thread for the duration of a
``with`` block (threadpoolctl) and restores them afterwards.
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def single_threaded_blas():
    return threadpool_limits(limits=1, user_api="blas")
