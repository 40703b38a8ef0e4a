"""The moves of the R&G sampler, one module per kind."""
