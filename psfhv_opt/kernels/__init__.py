"""Algorithm kernels, written once against an array namespace ``xp`` (numpy or JAX).

The pieces of DP and ECMS that are arithmetic rather than bookkeeping live here, so that
the numpy strategies (:mod:`psfhv_opt.strategies`) and the compiled programs
(:mod:`psfhv_opt.compiled`, the same kernels under ``jax.jit``) run one definition:

* :mod:`~.dp`: the terminal cost (a linear penalty outside a window), locating states on
  an equally spaced grid, the cost-to-go between the nodes (linear, and the monotone
  cubic of the boundary method), the Bellman minimum of one step over its candidate
  parts;
* :mod:`~.ecms`: the admissibility rule (feasible, SOC kept in [0, 1], the shift limit)
  and the selection of the admissible candidate with the least equivalent power.

This floor imports only :mod:`psfhv_opt.backend`; nothing here knows a strategy.
"""

from psfhv_opt.kernels import dp, ecms

__all__ = ["dp", "ecms"]
