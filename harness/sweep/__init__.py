"""Sweeps on dask.distributed (issue 16): ``scheduler`` (where tasks run: in-process, ``local:N``,
``tcp://HOST:PORT``), ``graph`` (the cached jobs of :mod:`harness.experiments.plan` as one task graph),
``spec`` (the sweep file, ``prt-harness sweep SPEC.toml``) and ``drive`` (graph, then run_scene in the
client). Nothing is imported or started at import."""
