"""Print reports/latest/claims.csv as a Markdown table (for the README), with the report's date and commit."""
import csv
import re
import sys
from pathlib import Path

d = Path(sys.argv[1] if len(sys.argv) > 1 else "reports/latest")
rows = list(csv.DictReader(open(d / "claims.csv")))
html = (d / "index.html").read_text()
m = re.search(r"\(([0-9-]+ [0-9:]+), commit <code>([0-9a-f]+|unknown)</code>, ([0-9.]+) s\)", html)
if m:
    print(f"Full default run of {m.group(1)} UTC, commit `{m.group(2)}`, {float(m.group(3)) / 60:.1f} min on 2 cores "
          f"([report]({d}/index.html), [claims.csv]({d}/claims.csv), [metrics.csv]({d}/metrics.csv)):\n")
print("| scene | claim | criterion | paper | measured | holds |")
print("|---|---|---|---|---|---|")
for r in rows:
    print(f"| {r['scene']} | {r['claim']} | {r['criterion']} | {r['paper_value']} | {r['measured_value']} | **{r['holds']}** |")
