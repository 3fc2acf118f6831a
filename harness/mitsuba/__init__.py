"""Mitsuba 3 ground truth of the very scene PRT renders: the variant chosen at run time
(:mod:`~harness.mitsuba.variant`), references rendered from the same arrays, cached and converged
(:mod:`~harness.mitsuba.reference`), the rotated frame for a sun on the map's pole
(:mod:`~harness.mitsuba.frame`) and the XML export (:mod:`~harness.mitsuba.export_xml`). Nothing here
imports Mitsuba at import time."""
