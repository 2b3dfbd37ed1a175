"""Pairs of an abba.sh session: `python3 abba.py RUNS.csv A B` prints the medians of A's and
B's runs and, over the pairs of each half-round (runs A-B-B-A: (1,2) and (4,3) of every
round), the median and range of B / A (above 1: A faster)."""
import csv, statistics, sys
path, a, b = sys.argv[1:4]
rows = list(csv.DictReader(open(path)))
cols = ["per_1000_steps_s", "collect_per_1000_s", "update_per_1000_s", "gradient_step_ms", "machine_gflops"]
for v in [a, b]:
    sel = [r for r in rows if r["run"].split("-")[1] == v]
    print(v, len(sel), "runs, medians:",
          ", ".join(f"{c} {statistics.median(float(r[c]) for r in sel):.3f}" for c in cols))
pairs = [(rows[i], rows[i + 1]) for i in range(0, len(rows), 4)] + \
        [(rows[i + 3], rows[i + 2]) for i in range(0, len(rows), 4)]
for c in cols[:4]:
    ratios = [float(y[c]) / float(x[c]) for x, y in pairs]
    print(f"{b}/{a} {c}: median {statistics.median(ratios):.2f} "
          f"(range {min(ratios):.2f}-{max(ratios):.2f}, {len(ratios)} pairs)")
