#!/usr/bin/env bash
# The main job end to end on the embedded synthetic dataset (run by `make demo`).
set -euo pipefail
OUT=${OUT:-demo-out}
HOI=${HOI:-.venv/bin/hoi}
mkdir -p "$OUT"
echo "== 1. synthetic GRAB-layout dataset and MANO-format model -> $OUT/grab-synth"
$HOI synth grab "$OUT/grab-synth" --seed 0
echo "== 2. load the MANO model (restricted unpickler, no chumpy)"
$HOI mano "$OUT/grab-synth/mano"
echo "== 3. prepare the store -> $OUT/grab.zarr"
$HOI prepare grab "$OUT/grab-synth" --mano "$OUT/grab-synth/mano" --out "$OUT/grab.zarr" --overwrite --workers 2
echo "== 4. inspect and validate"
$HOI inspect "$OUT/grab.zarr"
$HOI validate "$OUT/grab.zarr"
echo "== 5. perturb (balanced: 0.01 m, 0.05 rad, 0.3 PCA), a smoothing baseline, and evaluate"
$HOI perturb "$OUT/grab.zarr" --mode balanced --seed 0 --workers 2 --overwrite
$HOI baseline "$OUT/grab.zarr" --view perturbed/balanced --method gaussian --sigma 2 --name gaussian --overwrite
$HOI eval "$OUT/grab.zarr" --split test --pred perturbed/balanced --pred predictions/gaussian
echo "== 6. train HST-Net (tiny preset, a short CPU smoke run) -> $OUT/runs/tiny"
rm -rf "$OUT/runs/tiny"
$HOI train "$OUT/grab.zarr" --view perturbed/balanced --out "$OUT/runs/tiny" --preset tiny --steps 30 \
    --batch-size 8 --val-every 15 --quiet
echo "== 7. refine the test split and regenerate Table 1 (smoke run: tiny model, tiny synthetic data)"
$HOI refine "$OUT/grab.zarr" --checkpoint "$OUT/runs/tiny/best.pt" --view perturbed/balanced --name tiny \
    --iterations 60 --overwrite --quiet
$HOI report "$OUT/grab.zarr" --table 1 --checkpoint "$OUT/runs/tiny/best.pt" --iterations 60 --smoke
echo "== 8. look at a test sequence: an offline HTML page and a PNG grid"
SEQ=$(.venv/bin/python -c "import sys, zarr; print(zarr.open_group(sys.argv[1], mode='r')['test/sequences/name'][0])" "$OUT/grab.zarr")
$HOI show "$OUT/grab.zarr" --sequence "$SEQ" --views clean,perturbed/balanced,predictions/tiny --out "$OUT/sequence.html"
$HOI show "$OUT/grab.zarr" --sequence "$SEQ" --views clean,perturbed/balanced,predictions/tiny --out "$OUT/sequence.png" \
    --frames 5,25,45 --width 320 --height 240
$HOI plot "$OUT/runs/tiny" --out "$OUT/runs/tiny/curves.png"
echo
echo "demo output: $OUT/ (grab-synth/ = source files, grab.zarr = the store, runs/tiny = the training run,"
echo "  sequence.html / sequence.png = a test sequence, clean vs perturbed vs refined)"
