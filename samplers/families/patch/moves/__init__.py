"""The patch sampler's moves, one module per kind (each scores proposals on the collapsed likelihood).

* :mod:`.common` -- scoring and committing proposals; the acceptance test;
* :mod:`.fixed` -- random walks of one component's place, yaw and edges;
* :mod:`.allocation` -- allocations, then weights, t and beta_t by Gibbs;
* :mod:`.hyper` -- the detection falloff kappa;
* :mod:`.splitmerge` -- split / merge along and up the plane;
* :mod:`.birthdeath` -- birth (library or prior) / death.
"""
