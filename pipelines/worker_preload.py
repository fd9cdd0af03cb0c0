"""Imported once by the server local dask workers are forked from (:data:`pipelines.runner.WORKER_PRELOAD`):
prepare's imports and compiled loops (:func:`pipelines.prepare.warm_up`), so that every worker
forked from it has them at no cost of its own."""

from pipelines.prepare import warm_up

warm_up()
