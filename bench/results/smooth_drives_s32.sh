# five synth --sequence drives of the current renderer and drive model, each run and scored by the submitted code
# (session 32: after the default path's RANSAC restarts)
mkdir -p /tmp/s32/drv && cd /work/main
for seed in 2 5 7 11 13; do
  d=/tmp/s32/drv/drv_$seed; rm -rf $d ${d}run
  python -m geomono synth --out $d --frames 150 --seed $seed --sequence > /dev/null 2>&1
  python -m geomono run $d --out ${d}run --calib $d/calib/000000.txt --quiet --no-overlay > /dev/null 2>&1
  echo "== seed $seed"
  python bench/smoothing.py --synth $d --run ${d}run 2>/dev/null | grep -E "truth std|^\| (raw|Kalman|Kalman \+ look-ahead) "
done
