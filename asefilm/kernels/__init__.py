"""numba kernels: functions on arrays and scalars only (no Atoms, no files).

Tiers, as in JAX-MD: a scalar interaction law (:mod:`.hertz`), the geometry of
a contact (:mod:`.geometry`), the sum over a neighbour list (:mod:`.cellcell`)
and the neighbour list itself (:mod:`.neighbors`).  Slow, readable references
live in :mod:`asefilm.reference`.
"""
