# bash run.sh OUT: every figure of README.md, with PYTHONPATH at the checkout to measure
d=$(dirname "$0")
for s in linear quadratic ugimp; do for mu in 0.0 0.4; do python3 $d/incline.py $s $mu; done; done 2>/dev/null
for s in linear quadratic ugimp; do python3 $d/stack.py $s 8000; done 2>/dev/null
for c in 0.5 1 2; do python3 $d/../cpu-2026-12-18-contact-touch/cubes.py $c touch; done 2>/dev/null
