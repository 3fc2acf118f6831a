"""harness: Mitsuba 3 references, metrics, experiments, sweeps on dask.distributed, reports and the command line."""
