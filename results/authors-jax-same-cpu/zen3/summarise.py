"""Pair each authors' run with ours from the same half-round (ABBA order) and print the
per-1000-step seconds and their ratio. Authors': (t(8400) - t(5400)) / 3 from the
time-stamped Step lines of logs/authors-<algo>-<half>.log; ours: harness bench's
per_1000_steps_s in ours/ours-<algo>-<half>.csv (run.sh wrote them to /tmp/ab/ours-<algo>-<half>/bench.csv).
Run from this folder: `python3 summarise.py`."""
import csv, glob, os, re, statistics, sys
root = sys.argv[1] if len(sys.argv) > 1 else "."
def authors(path):
    t = {}
    for line in open(path):
        m = re.search(r'^\S+ (\d+\.\d+) \| .*Step:\s+(\d+) \| Average return', line)
        if m: t[int(m.group(2))] = float(m.group(1))
    return (t[8400] - t[5400]) / 3.0 if 8400 in t and 5400 in t else None
def ours(d):
    with open(d) as f:
        row = next(csv.DictReader(f))
    return float(row["per_1000_steps_s"]), float(row["gradient_step_ms"]), float(row["machine_gflops"])
# (label, algorithm, which half-rounds, our runs' name): DualSMC's `ref-*` halves are ours
# in reference mode (dsmc-ref.sh) against the same driver of theirs; `dvrl-auto` runs are
# ours with `gradients = "autodiff"` (dvrl-fused.sh) in the same half-rounds as `dvrl`,
# and `slac-auto` likewise for SLAC (slac-fused.sh).
for label, algo, ref, name in [("slac", "slac", False, "slac"),
                               ("slac, ours with gradients = autodiff", "slac", False, "slac-auto"),
                               ("dvrl", "dvrl", False, "dvrl"),
                               ("dvrl, ours with gradients = autodiff", "dvrl", False, "dvrl-auto"),
                               ("dualsmc", "dualsmc", False, "dualsmc"),
                               ("dualsmc, ours in reference mode", "dualsmc", True, "dualsmc")]:
    ratios = []
    print(f"\n{label}: half-round | authors s/1000 | ours s/1000 (gradient step ms, machine_gflops) | ratio")
    halves = sorted({os.path.basename(p)[len(f"authors-{algo}-"):-4] for p in glob.glob(f"{root}/logs/authors-{algo}-*.log")})
    halves = [h for h in halves if h.startswith("ref-") == ref]
    for h in halves:
        a = authors(f"{root}/logs/authors-{algo}-{h}.log")
        d = f"{root}/ours/ours-{name}-{h}.csv"
        if a is None or not os.path.exists(d):
            continue
        o, g, mg = ours(d)
        ratios.append(a / o)
        print(f"  {h:>4} | {a:7.3f} | {o:7.3f} ({g:6.2f}, {mg:5.1f}) | {a/o:5.2f}")
    if ratios:
        print(f"  pairs {len(ratios)}: ratio median {statistics.median(ratios):.2f}, min {min(ratios):.2f}, max {max(ratios):.2f}")
