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
$HOI eval "$OUT/grab.zarr" --split test --view perturbed/balanced --view predictions/gaussian
echo "== 6. train HST-Net (tiny preset, a short CPU smoke run) -> $OUT/runs/tiny"
rm -rf "$OUT/runs/tiny"
$HOI train "$OUT/grab.zarr" --view perturbed/balanced --out "$OUT/runs/tiny" --preset tiny --steps 30 \
    --batch-size 8 --val-every 15 --quiet
echo "== 7. refine the test split and regenerate Table 1 (smoke run: tiny model, tiny synthetic data)"
$HOI refine "$OUT/grab.zarr" --checkpoint "$OUT/runs/tiny/best.pt" --view perturbed/balanced --name tiny \
    --iterations 60 --overwrite --quiet
$HOI report "$OUT/grab.zarr" --table 1 --checkpoint "$OUT/runs/tiny/best.pt" --iterations 60 --smoke
echo "== 8. read the store as a library (hoidata.open_store: scripts/read_store.py), list its sequences"
$HOI inspect "$OUT/grab.zarr" --sequences
.venv/bin/python scripts/read_store.py "$OUT/grab.zarr" --split test --view perturbed/balanced | tee "$OUT/read_store.txt"
read -r SEQ HAND < <(tail -n 1 "$OUT/read_store.txt")  # the sequence-hand the perturbation hurt most
echo "== 9. look at $SEQ ($HAND hand): an offline HTML page, a PNG grid, and per-frame meshes for MeshLab/Blender"
$HOI show "$OUT/grab.zarr" --sequence "$SEQ" --hand "$HAND" --view clean,perturbed/balanced,predictions/tiny \
    --out "$OUT/sequence.html"
$HOI show "$OUT/grab.zarr" --sequence "$SEQ" --hand "$HAND" --view clean,perturbed/balanced,predictions/tiny \
    --out "$OUT/sequence.png" --frames 5,25,45 --width 320 --height 240
$HOI plot "$OUT/runs/tiny" --out "$OUT/runs/tiny/curves.png"
$HOI export "$OUT/grab.zarr" --sequence "$SEQ" --hand "$HAND" --view predictions/tiny --world --format ply \
    --out "$OUT/export" --overwrite --quiet
echo
echo "demo output: $OUT/ (grab-synth/ = source files, grab.zarr = the store, runs/tiny = the training run,"
echo "  sequence.html / sequence.png = a test sequence, clean vs perturbed vs refined,"
echo "  export/ = its refined hand and the object as one PLY mesh each per frame, in the source's frame)"
