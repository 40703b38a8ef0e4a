"""The moves of the plane family's sampler, one module per kind."""
