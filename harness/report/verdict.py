"""The README's Results section, generated from a run's claims.csv and metrics.csv (issue 12, finding 7),
so the verdict can never disagree with the run: every number in it is counted or read from those files.

The section sits in README.md between the marker comments :data:`BEGIN` and :data:`END`;
:func:`splice` replaces what is between them. ``scripts/verdict.py`` does it from the command line and
``prt-harness reproduce-paper --readme README.md`` after a run; every run also writes the section
alone as ``DIR/verdict.md``.

Layout read (issue 12's interface): claims.csv columns ``scene, claim, criterion, region, judged_by,
paper_value, measured_value, decided_by, holds, at_least_paper, matches_paper`` (older files with fewer
columns work: absent columns are left out), ``holds`` one of :data:`HOLDS`; metrics.csv's
``scene, experiment, reference_spp`` and, where present, ``reference_rel_noise`` and
``reference_converged``. The run line (date, commit, minutes, cores) comes from ``DIR/run.json``
(written beside them by :func:`harness.report.report.write_report`), else from index.html's header.
"""
from __future__ import annotations

import csv
import json
import os
import re

#: the marker comments around the generated section in README.md
BEGIN = "<!-- verdict:begin -->"


END = "<!-- verdict:end -->"


#: the values of claims.csv's ``holds``, in the order the verdict counts them, with their words
HOLDS = {"yes": "hold", "no": "do not hold", "at floor": "are at PRT's floor",
         "reference not converged": "have a reference that did not converge"}


#: claims.csv columns shown in the README table, with their headings (absent ones are left out)
TABLE_COLUMNS = {"scene": "scene", "claim": "claim", "criterion": "criterion", "region": "region",
                 "judged_by": "judged by", "paper_value": "paper", "measured_value": "measured",
                 "decided_by": "decided by", "holds": "holds", "at_least_paper": "at least the paper's",
                 "matches_paper": "matches the paper's figure"}


def read_rows(path) -> list:
    """Rows of a CSV file as dicts (strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_meta(report_dir) -> dict:
    """``{date, commit, seconds, cores}`` of a run: ``run.json`` beside its CSVs, else parsed from the
    header of its index.html (reports written before run.json existed); missing values are None."""
    p = os.path.join(report_dir, "run.json")
    if os.path.exists(p):
        with open(p) as f:
            m = json.load(f)
        return {"date": m.get("date"), "commit": m.get("commit"), "seconds": m.get("seconds"),
                "cores": m.get("cores") or _cores(m.get("machine", ""))}
    meta = {"date": None, "commit": None, "seconds": None, "cores": None}
    p = os.path.join(report_dir, "index.html")
    if os.path.exists(p):
        with open(p) as f:
            html = f.read()
        m = re.search(r"\(([0-9-]+ [0-9:]+), commit <code>([0-9a-f]+|unknown)</code>, ([0-9.e+]+) s\)", html)
        if m:
            meta.update(date=m.group(1), commit=m.group(2), seconds=float(m.group(3)))
        m = re.search(r"machine</td><td class=\"l\">[^<]*?(\d+) cores", html)
        if m:
            meta["cores"] = int(m.group(1))
    return meta


def _cores(machine: str):
    m = re.search(r"(\d+) cores", machine or "")
    return int(m.group(1)) if m else None


def _uniq(values) -> list:
    out = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def _list(words) -> str:
    words = list(words)
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " and " + words[-1]


def _count(rows, holds) -> int:
    return sum(1 for r in rows if r.get("holds") == holds)


def _num(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if x == x else None  # NaN: no value


def _pct(x) -> str:
    return f"{100 * x:.3g} %"


def overall(claims) -> str:
    """The first sentence: how many rows hold, do not, are at the floor, have no converged reference."""
    scenes = _uniq(r["scene"] for r in claims)
    crits = _uniq(r.get("criterion", "") for r in claims)
    parts = [f"{_count(claims, h)} {w}" for h, w in HOLDS.items() if h in ("yes", "no") or _count(claims, h)]
    other = sum(1 for r in claims if r.get("holds") not in HOLDS)
    if other:
        parts.append(f"{other} say something else")
    return (f"Of the {len(claims)} claim rows of this run ({_n(len(scenes), 'scene')}: {_list(scenes)}; "
            f"{'criterion' if len(crits) == 1 else 'criteria'} {_list(f'`{c}`' for c in crits)}), {_list(parts)}.")


def _n(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


def by_criterion(claims) -> list:
    """One sentence per criterion: rows that hold, split by how they were judged; scenes where all or none hold."""
    out = []
    for c in _uniq(r.get("criterion", "") for r in claims):
        rows = [r for r in claims if r.get("criterion", "") == c]
        s = f"`{c}`: {_count(rows, 'yes')} of {len(rows)} rows hold"
        if any(r.get("judged_by") for r in rows):
            how = [f"{_count([r for r in rows if r.get('judged_by') == j], 'yes')} of "
                   f"{sum(1 for r in rows if r.get('judged_by') == j)} {j}" for j in _uniq(r.get("judged_by") for r in rows)]
            s += f" ({_list(how)})"
        extra = [f"{_count(rows, h)} {HOLDS[h].replace('have', 'with').replace('are ', '')}"
                 for h in ("at floor", "reference not converged") if _count(rows, h)]
        if extra:
            s += f"; {_list(extra)}"
        scenes = _uniq(r["scene"] for r in rows)
        every = [sc for sc in scenes if all(r["holds"] == "yes" for r in rows if r["scene"] == sc)]
        none = [sc for sc in scenes if not any(r["holds"] == "yes" for r in rows if r["scene"] == sc)]
        if every:
            s += f"; every row holds on {_list(every)}"
        if none:
            s += f"; no row holds on {_list(none)}"
        out.append(s + ".")
    return out


def by_claim(claims) -> list:
    """One sentence per claim: the paper's value, the rows that hold per criterion (with their measured
    values where few), and for the ratio claims how many are at least the paper's and match its figure."""
    out = []
    for claim in _uniq(r["claim"] for r in claims):
        rows = [r for r in claims if r["claim"] == claim]
        paper = _uniq(r.get("paper_value", "") for r in rows)
        s = f"*{claim}* (paper: {'; '.join(p for p in paper if p)}): "
        per = []
        for c in _uniq(r.get("criterion", "") for r in rows):
            rc = [r for r in rows if r.get("criterion", "") == c]
            yes = [r for r in rc if r["holds"] == "yes"]
            where = " · ".join(_where(r, rc) for r in yes)
            per.append(f"`{c}` {len(yes)} of {len(rc)}" + (f" ({where})" if yes else ""))
        s += "; ".join(per)
        ratio = [r for r in rows if r.get("at_least_paper", "-") not in ("-", "", None)]
        if ratio:
            s += (f". At least as good as the paper's figure in {sum(r['at_least_paper'] == 'yes' for r in ratio)} of "
                  f"{len(ratio)} rows; within {_slack()} of the paper's figure in "
                  f"{sum(r.get('matches_paper') == 'yes' for r in ratio)} of {len(ratio)}")
        out.append(s + ".")
    return out


def _slack() -> str:
    """The tolerance of "matches the paper's figure", from the judging's own constant
    (``harness.experiments.claims.CLAIM_RATIO_SLACK``: the fraction s of the window ``[1 - s, 1 + s]``
    x the paper's ratio)."""
    from harness.experiments.claims import CLAIM_RATIO_SLACK

    return f"+-{100 * float(CLAIM_RATIO_SLACK):.3g} %"


def _where(r, rows) -> str:
    """``scene[, region][, judged by]: measured value`` of a row, naming only what tells it apart."""
    tags = [r["scene"]]
    for k in ("region", "judged_by"):
        if len(_uniq(x.get(k) for x in rows)) > 1:
            tags.append(str(r.get(k)))
    return f"{' '.join(tags)}: {r.get('measured_value', '')}"


def references(metrics) -> str:
    """The references' spp and measured noise per scene, from metrics.csv (empty when it has no such columns)."""
    rows = [r for r in metrics if r.get("experiment") in ("fig2", "fig3")] or metrics
    scenes = _uniq(r["scene"] for r in rows)
    if not scenes:
        return ""
    spp = _uniq(r.get("reference_spp", "") for r in rows if r.get("reference_spp"))
    s = f"The references: {_list(spp)} spp" if spp else "The references"
    noise = {sc: _num(next((r.get("reference_rel_noise") for r in rows if r["scene"] == sc), None)) for sc in scenes}
    have = {k: v for k, v in noise.items() if v is not None}
    if have:
        lo, hi = min(have, key=have.get), max(have, key=have.get)
        s += (f", relative noise (two seeds) from {_pct(have[lo])} ({lo}) to {_pct(have[hi])} ({hi})")
    conv = {sc: next((r.get("reference_converged") for r in rows if r["scene"] == sc), None) for sc in scenes}
    if any(v in ("yes", "no") for v in conv.values()):
        bad = [sc for sc, v in conv.items() if v == "no"]
        s += ("; converged on every scene" if not bad else f"; not converged on {_list(bad)}")
    return s + "."


def run_line(meta, report_dir) -> str:
    """``Full default run of <date> UTC, commit <c>, <m> min on <n> cores (links):``, from the run's metadata."""
    d = report_dir.rstrip("/")
    when = f" of {meta['date']} UTC" if meta.get("date") else ""
    commit = f", commit `{meta['commit']}`" if meta.get("commit") else ""
    mins = f", {float(meta['seconds']) / 60:.1f} min" if meta.get("seconds") is not None else ""
    cores = f" on {meta['cores']} cores" if meta.get("cores") else ""
    return (f"Full default run{when}{commit}{mins}{cores} ([report]({d}/index.html), [claims.csv]({d}/claims.csv), "
            f"[metrics.csv]({d}/metrics.csv)):")


def claims_table(claims) -> str:
    """claims.csv as a Markdown table (the columns of :data:`TABLE_COLUMNS` it has), ``holds`` in bold."""
    cols = [c for c in TABLE_COLUMNS if claims and c in claims[0]]
    lines = ["| " + " | ".join(TABLE_COLUMNS[c] for c in cols) + " |", "|" + "---|" * len(cols)]
    for r in claims:
        cells = [f"**{r[c]}**" if c == "holds" else str(r.get(c, "")) for c in cols]
        lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    return "\n".join(lines)


def verdict_section(claims, metrics, meta, report_dir: str = "reports/published") -> str:
    """The README's generated Results section (Markdown, without the markers) from the rows of claims.csv
    and metrics.csv and the run's metadata (:func:`read_meta`)."""
    d = report_dir.rstrip("/")
    head = (f"<!-- generated by scripts/verdict.py from {d}/claims.csv and {d}/metrics.csv: do not edit by hand, "
            f"rerun it -->")
    if not claims:
        return f"{head}\n\n**Verdict.** This run judged no claim.\n\n{run_line(meta, report_dir)} (no claims)\n"
    paras = [f"**Verdict.** {overall(claims)}", " ".join(by_criterion(claims)), "\n\n".join(by_claim(claims))]
    ref = references(metrics)
    if ref:
        paras.append(ref)
    return "\n\n".join([head, *paras, run_line(meta, report_dir), claims_table(claims)]) + "\n"


def verdict_from_dir(report_dir, link_dir: str | None = None) -> str:
    """:func:`verdict_section` of the CSVs in ``report_dir`` (links in it point at ``link_dir``, default
    ``report_dir``)."""
    claims = read_rows(os.path.join(report_dir, "claims.csv"))
    mp = os.path.join(report_dir, "metrics.csv")
    metrics = read_rows(mp) if os.path.exists(mp) else []
    return verdict_section(claims, metrics, read_meta(report_dir), link_dir or os.fspath(report_dir))


def splice(text: str, section: str) -> str:
    """``text`` (a README) with what lies between :data:`BEGIN` and :data:`END` replaced by ``section``.
    Raises :class:`prt.errors.InputError` unless each marker occurs exactly once, BEGIN first."""
    from prt.errors import InputError

    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise InputError(f"README: needs exactly one {BEGIN} line followed by one {END} line around the verdict")
    a = text.index(BEGIN) + len(BEGIN)
    b = text.index(END)
    return text[:a] + "\n" + section.strip("\n") + "\n" + text[b:]


def update_readme(readme, report_dir, link_dir: str | None = None) -> bool:
    """Write the verdict of ``report_dir`` into ``readme`` between the markers (atomically); True when
    the file changed."""
    from prt.io import atomic_path

    with open(readme) as f:
        old = f.read()
    new = splice(old, verdict_from_dir(report_dir, link_dir))
    if new == old:
        return False
    with atomic_path(os.fspath(readme), suffix=".md") as tmp:
        with open(tmp, "w") as f:
            f.write(new)
    return True
