"""Mean of the last five evaluations per seed of the runs below folder A and below the
folders B..., their mean ± SE, paired differences on common seeds, and two permutation
tests (unpaired on the means, paired by sign flips; 20 000 draws, fixed seed).

    python3 compare.py A B [B ...]
"""
import csv,glob,re,random,statistics as st,sys
def last5(d):
    out={}
    for f in glob.glob(d+'/**/seed-*.csv',recursive=True):
        m=re.search(r'seed-(\d+)\.csv$',f)
        if not m:
            continue  # a run's partial CSV
        s=int(m.group(1))
        r=list(csv.DictReader(open(f)))
        out[s]=sum(float(x['average_return']) for x in r[-5:])/5
    return out
a=last5(sys.argv[1]); b={}
for d in sys.argv[2:]: b.update(last5(d))
common=sorted(set(a)&set(b))
diff=[a[s]-b[s] for s in common]
print(f"A {sys.argv[1]}: n={len(a)} mean {st.mean(a.values()):.2f} ± {st.stdev(a.values())/len(a)**.5:.2f} sd {st.stdev(a.values()):.2f} median {st.median(a.values()):.2f}")
print(f"B: n={len(b)} mean {st.mean(b.values()):.2f} ± {st.stdev(b.values())/len(b)**.5:.2f} sd {st.stdev(b.values()):.2f} median {st.median(b.values()):.2f}")
if len(common)>1: print(f"paired on {len(common)} seeds: mean diff {st.mean(diff):+.2f} (sd {st.stdev(diff):.2f}), A better on {sum(d>0 for d in diff)}; median {st.median(diff):+.2f}")
# two-sample permutation on means, and Mann-Whitney U
A=list(a.values()); B=list(b.values()); obs=st.mean(A)-st.mean(B)
pool=A+B; rng=random.Random(0); cnt=0; R=20000
for _ in range(R):
    rng.shuffle(pool); x=pool[:len(A)]; y=pool[len(A):]
    if abs(st.mean(x)-st.mean(y))>=abs(obs)-1e-12: cnt+=1
U=sum((x>y)+0.5*(x==y) for x in A for y in B)
print(f"unpaired: diff of means {obs:+.2f}, two-sided permutation p = {cnt/R:.4f}; U = {U} of {len(A)*len(B)}")
# paired sign-flip permutation
if len(common)<2: sys.exit()
cnt=0
for _ in range(R):
    m=st.mean(d if rng.random()<.5 else -d for d in diff)
    if abs(m)>=abs(st.mean(diff))-1e-12: cnt+=1
print(f"paired sign-flip permutation p = {cnt/R:.4f}")
