"""Measuring PRT images against the Mitsuba reference: the metrics over the one comparison mask
(:mod:`~harness.evaluation.metrics`), the error decomposition (:mod:`~harness.evaluation.agreement`)
and Fig. 2's near and far regions defined from the geometry (:mod:`~harness.evaluation.regions`)."""
