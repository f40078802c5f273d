"""Recomputes, with scipy.stats, the tests `learner report` prints (tests/tests/stats.rs).

Reads a CSV of contrasts written by the Rust side: per row the contrast's inputs (the cell
means, standard errors, seed counts and coefficients, `;`-separated) and what the Rust code
got (t, df, p, 95 % interval, Holm-adjusted p within its family); and, optionally, a CSV of
two samples per row with the Rust Mann-Whitney p. Prints one line per
disagreement and `ok <rows>` when there is none.
"""
import csv
import math
import sys

import numpy as np
from scipy import stats


def close(a, b, rel=1e-7, abs_=1e-9):
    if math.isnan(a) and math.isnan(b):
        return True
    return abs(a - b) <= max(abs_, rel * max(abs(a), abs(b)))


def holm(ps):
    """Holm's step-down adjustment, written from its definition (not from the Rust code)."""
    m = len(ps)
    order = sorted(range(m), key=lambda i: ps[i])
    out = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out


def main(path, ranks=None):
    rows = list(csv.DictReader(open(path, newline="")))
    bad = []
    families = {}
    for r in rows:
        means = [float(x) for x in r["means"].split(";")]
        ses = [float(x) for x in r["ses"].split(";")]
        ns = [int(x) for x in r["ns"].split(";")]
        coef = [float(x) for x in r["coef"].split(";")]
        est = sum(c * m for c, m in zip(coef, means))
        var_terms = [c * c * s * s for c, s in zip(coef, ses)]
        se = math.sqrt(sum(var_terms))
        df = sum(var_terms) ** 2 / sum(v * v / (n - 1) for v, n in zip(var_terms, ns))
        t = est / se
        p = 2 * stats.t.sf(abs(t), df)
        if len(means) == 2 and coef == [1.0, -1.0]:
            # Two cells: scipy's own Welch test from the summary statistics.
            sd = [s * math.sqrt(n) for s, n in zip(ses, ns)]
            res = stats.ttest_ind_from_stats(means[0], sd[0], ns[0], means[1], sd[1], ns[1], equal_var=False)
            t, p = float(res.statistic), float(res.pvalue)
        half = stats.t.ppf(0.975, df) * se
        want = {"t": t, "df": df, "p": p, "ci_low": est - half, "ci_high": est + half}
        for k, v in want.items():
            if not close(float(r[k]), v):
                bad.append(f"{r['name']}: {k} rust {r[k]} scipy {v!r}")
        families.setdefault(r["family"], []).append((r, p))
    for fam, members in families.items():
        if fam == "":
            continue
        adj = holm([p for _, p in members])
        for (r, _), a in zip(members, adj):
            if not close(float(r["holm_p"]), a):
                bad.append(f"{r['name']}: holm rust {r['holm_p']} python {a!r}")
    for r in list(csv.DictReader(open(ranks, newline=""))) if ranks else []:
        a = [float(x) for x in r["a"].split(";")]
        b = [float(x) for x in r["b"].split(";")]
        p = float(stats.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic").pvalue)
        if not close(float(r["p"]), p, rel=1e-6):
            bad.append(f"{r['name']}: Mann-Whitney p rust {r['p']} scipy {p!r}")
        rows.append(r)
    for line in bad:
        print(line)
    print(f"ok {len(rows)}" if not bad else f"{len(bad)} disagreements in {len(rows)} rows")
    return 0 if not bad else 1


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None))
