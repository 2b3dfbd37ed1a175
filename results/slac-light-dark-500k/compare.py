"""Per seed of each run directory: the mean of the last five evaluations, the mean of the
evaluations of the last 50 000 steps, the best evaluation, the largest x of the final mean
belief path and the wall time; then the mean ± SE over seeds, and for two directories the
paired difference on their common seeds."""
import csv, sys, glob, os, statistics as st

def runs(d):
    out = {}
    for f in sorted(glob.glob(d + '/light-dark-2d/*/seed-*.csv')):
        if 'partial' in f:
            continue
        seed = int(os.path.basename(f)[5:-4])
        r = list(csv.DictReader(open(f)))
        ret = [float(x['average_return']) for x in r]
        last = int(r[-1]['step'])
        tail = [float(x['average_return']) for x in r if int(x['step']) > last - 50000]
        bel = os.path.join(os.path.dirname(f), 'beliefs', 'seed-%d' % seed, 'light_dark_belief.csv')
        xmax = max(float(x['mean_x']) for x in csv.DictReader(open(bel)))
        out[seed] = (sum(ret[-5:]) / 5, sum(tail) / len(tail), max(ret), xmax, float(r[-1]['wall_time_s']))
    return out

res = {d: runs(d) for d in sys.argv[1:]}
for d, rs in res.items():
    print(d)
    for s, (l5, t50, best, xm, wall) in rs.items():
        print('  seed %d: last five %.2f, last 50k %.2f, best %.2f, largest mean x %.2f, %.0f s' % (s, l5, t50, best, xm, wall))
    for i, name in [(0, 'last five'), (1, 'last 50k')]:
        v = [r[i] for r in rs.values()]
        if len(v) > 1:
            print('  %s: %.2f ± %.2f (SD %.2f, n %d)' % (name, st.mean(v), st.stdev(v) / len(v) ** .5, st.stdev(v), len(v)))
if len(res) == 2:
    (a, ra), (b, rb) = res.items()
    common = sorted(set(ra) & set(rb))
    for i, name in [(0, 'last five'), (1, 'last 50k')]:
        diff = [rb[s][i] - ra[s][i] for s in common]
        if len(diff) > 1:
            print('paired %s (second − first) on seeds %s: %.2f ± %.2f, better on %d of %d' % (
                name, common, st.mean(diff), st.stdev(diff) / len(diff) ** .5, sum(x > 0 for x in diff), len(diff)))
