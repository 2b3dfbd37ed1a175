#!/bin/bash
# Prints summary.txt (run from this folder: `bash summary.sh > summary.txt`): the baselines'
# pairs (../zen3/summarise.py; its autodiff rows have no runs here), the authors' P3O
# iterations (../zen3/p3o_iter.py) and our benches' iteration_s.
cd "$(dirname "$0")"
python3 ../zen3/summarise.py . | grep -v -e '^$' -e 'ours with gradients = autodiff'
python3 ../zen3/p3o_iter.py logs/authors-p3o-1a.log logs/authors-p3o-1b.log logs/authors-p3o-pendulum.log
echo "ours, harness bench iteration_s:"
for f in ours/ours-p3o-*.csv; do
  echo "$(basename $f .csv) $(tail -1 $f | cut -d, -f7) (machine_gflops $(tail -1 $f | cut -d, -f16 | cut -c1-5))"
done
