"""Run a list of cells (scene, settings) under a ``--scheduler``: the graph of cached jobs on the
cluster (:mod:`harness.sweep.graph`), then each cell's run_scene in this process, where the
evaluations' inputs live (every mesh, transfer and reference a cache hit)."""
from __future__ import annotations

import sys

from harness.sweep.scheduler import IN_PROCESS, open_client, parse_scheduler


def run_cells(cells, scheduler: str = IN_PROCESS, *, progress=None, log=None) -> list:
    """``[SceneRun, ...]`` of ``cells`` (``[(scene, ReproduceConfig), ...]``) in order.

    ``scheduler`` (:func:`harness.sweep.scheduler.parse_scheduler`): in-process runs run_scene alone,
    exactly as before; otherwise the cached jobs run as a task graph first. ``progress``: a tqdm bar
    over the cells (its postfix shows the experiment); ``log``: where the dashboard link and the
    graph's summary go (default stderr)."""
    from harness.experiments.run import run_scene

    log = log or (lambda s: print(s, file=sys.stderr))
    spec = parse_scheduler(scheduler)
    if spec.kind != IN_PROCESS and cells:
        from harness.mitsuba.variant import setup_mitsuba
        from harness.sweep.graph import run_graph

        _, variant = setup_mitsuba()  # the client fixes the variant for the whole sweep
        with open_client(spec, variant, log=log) as client:
            g = run_graph(client, cells, variant, progress=progress is not None)
        computed = sum(1 for s in g.summaries if s["computed"])
        log(f"sweep graph: {g.planned} jobs, {g.cached} cached before, {len(g.summaries)} run as tasks "
            f"({computed} computed, {len(g.summaries) - computed} found cached by the task) in {g.seconds:.1f} s")
    runs = []
    for scene, cfg in cells:
        if progress is not None:
            progress.set_description(f"scene {scene.name}")
        runs.append(run_scene(scene, cfg, progress=progress))
        if progress is not None:
            progress.update(1)
    return runs
