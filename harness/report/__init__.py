"""Writing a reproduction: CSV files, index.html from templates/index.html.j2
(:mod:`~harness.report.report`), pictures (:mod:`~harness.report.figures`) and the verdict generated
from the CSVs (:mod:`~harness.report.verdict`)."""
