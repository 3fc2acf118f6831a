"""harness: Mitsuba 3 references, metrics, experiments, reports and the command line."""
