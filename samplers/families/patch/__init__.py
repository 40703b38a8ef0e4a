"""The sensor-space flat-patch family (``../shared/MODEL.md``, ``docs/patch_model.md``): k counts surfaces.

A component is a soft-edged vertical rectangle seen as the sensor sees it: its returns are a
density in (azimuth, elevation, range), uniform over the beam directions that meet it (less
those a nearer component takes), Gaussian in range about its plane.  Cut by concern:

* :mod:`.layout` -- the named fields of a state, the kernels' named tuples, the moves' statistics;
* :mod:`.density` -- the density and its normaliser (written once: EM, the sampler, the tests);
* :mod:`.prior` -- the priors;
* :mod:`.em`, :mod:`.select` -- MAP-EM from one start, and over K with its starts;
* :mod:`.moves` -- one module per kind of RJ move;
* :mod:`.sweep` -- a sweep composed of the moves, and the compiled loop;
* :mod:`.model` -- the sampler's Python face: model, chain state, ``run_chain``.
"""
