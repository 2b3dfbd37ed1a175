"""Run as `python3 p3o_iter.py logs/authors-p3o-1a.log logs/authors-p3o-1b.log logs/authors-p3o-pendulum.log`. Seconds per P3O iteration of the authors' driver: the intervals between consecutive
time-stamped per-iteration lines after the first (which includes JIT compilation)."""
import re, sys
for f in sys.argv[1:]:
    t = [float(m.group(1)) for l in open(f)
         if (m := re.search(r'^\S+ (\d+\.\d+) \| .*Step:\s+(\d+) \| Log marginal', l))]
    iv = [b - a for a, b in zip(t, t[1:])]
    print(f, "steady iterations (after the first):", " ".join("%.2f" % x for x in iv), "mean %.2f" % (sum(iv) / len(iv)))
