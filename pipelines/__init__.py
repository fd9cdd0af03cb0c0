"""pipelines: one module per command, composing hoidata's pure functions with dask."""
