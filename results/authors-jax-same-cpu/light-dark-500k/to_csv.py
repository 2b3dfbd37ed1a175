"""The learning curve in a time-stamped log of the authors' recurrent P3O driver (run.sh):
step, iteration, seconds since the untrained evaluation's line, average return, log
marginal and entropy. `python3 to_csv.py seed-K.log > seed-K.csv`."""
import csv, re, sys
rows, t0 = [], None
for line in open(sys.argv[1], newline="\n"):  # tqdm's \r are not line ends
    m = re.search(r'^\S+ (\d+\.\d+) \| .*Step:\s+(\d+) \|(?: Log marginal:\s+(\S+) \|)? Average return:\s+(\S+)(?: \| Entropy:\s+(\S+))?', line)
    if not m:
        continue
    t, step, logz, ret, ent = float(m.group(1)), int(m.group(2)), m.group(3), m.group(4), m.group(5)
    t0 = t if t0 is None else t0
    rows.append((step, len(rows), round(t - t0, 3), ret, logz or "", ent or ""))
out = csv.writer(sys.stdout)
out.writerow(["step", "iteration", "wall_since_first_eval_s", "average_return", "log_marginal", "entropy"])
out.writerows(rows)
