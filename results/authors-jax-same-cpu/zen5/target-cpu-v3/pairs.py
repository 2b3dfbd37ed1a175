"""Pair each default-build run of runs.csv with the x86-64-v3 run of the same session, job
and half-round; print the medians and the ratio default / v3 (above 1: v3 faster).
Run from this folder: `python3 pairs.py`."""
import csv, statistics
runs = {}
for r in csv.DictReader(open("runs.csv")):
    v = r["iteration_s"] if r["algorithm"] == "p3o" else r["per_1000_steps_s"]
    runs[(r["session"], r["task"], r["algorithm"], r["half"], r["build"])] = float(v)
jobs = sorted({(t, a) for (_, t, a, _, _) in runs})
for t, a in jobs:
    keys = sorted({(s, h) for (s, t2, a2, h, _) in runs if (t2, a2) == (t, a)})
    pairs = [(runs[(s, t, a, h, "base")], runs[(s, t, a, h, "v3")]) for s, h in keys
             if (s, t, a, h, "base") in runs and (s, t, a, h, "v3") in runs]
    ratios = [b / v for b, v in pairs]
    unit = "s per iteration" if a == "p3o" else "s per 1000 steps"
    print(f"{t} {a} ({unit}), {len(pairs)} pairs: default median {statistics.median(b for b, _ in pairs):.3f}, "
          f"v3 median {statistics.median(v for _, v in pairs):.3f}; default/v3 median {statistics.median(ratios):.2f} "
          f"(range {min(ratios):.2f}-{max(ratios):.2f})")
