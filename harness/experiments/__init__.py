"""The paper's experiments and their judging: settings (:mod:`~harness.experiments.config`), each
receiver's budgets (:mod:`~harness.experiments.budgets`), one scene's run (:mod:`~harness.experiments.run`),
the cached jobs of one scene's run, a sweep's tasks (:mod:`~harness.experiments.plan`),
the equal-quality search (:mod:`~harness.experiments.search`), the rules (:mod:`~harness.experiments.judging`),
the claims (:mod:`~harness.experiments.claims`), the lossy data size (:mod:`~harness.experiments.datasize`),
the memory estimate (:mod:`~harness.experiments.memory_estimate`) and the CI thresholds
(:mod:`~harness.experiments.thresholds`)."""
