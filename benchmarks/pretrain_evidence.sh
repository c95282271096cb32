#!/usr/bin/env bash
# The learning evidence of the pretrain issue: collect, segment (oracle, felzenszwalb), train the
# selector with the cpu preset, then summarise into RESULTS.md. About 30 minutes on 2 cores.
set -e
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
D=data/evidence
rm -rf $D; mkdir -p $D
/usr/bin/time -f "collect %e s" ftd collect --task walker_walk --episodes 16 --out $D/walker_walk --seed 0 --workers 2 --quiet
/usr/bin/time -f "segment oracle %e s" ftd segment $D/walker_walk --backend oracle --workers 2 --quiet
/usr/bin/time -f "segment felzenszwalb %e s" ftd segment $D/walker_walk --backend felzenszwalb --workers 2 --quiet
/usr/bin/time -f "pretrain oracle %e s" ftd pretrain-selector $D/walker_walk --backend oracle --preset cpu --steps 1500 --eval-every 250 --out $D/selector_oracle.pt --quiet
/usr/bin/time -f "pretrain felzenszwalb %e s" ftd pretrain-selector $D/walker_walk --backend felzenszwalb --preset cpu --steps 1500 --eval-every 250 --out $D/selector_felzenszwalb.pt --quiet
echo EVIDENCE DONE
python benchmarks/pretrain.py --evidence $D --steps 100
