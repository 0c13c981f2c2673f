cd /tmp/s25
for seed in 2 5 7 11 13; do
  for r in new old; do
    d=/tmp/s25/drv_${r}_$seed; rm -rf $d ${d}run
    if [ $r = new ]; then geomono synth --out $d --frames 150 --seed $seed --sequence > /dev/null 2>&1
    else (cd /tmp/s25/wt_old && PYTHONPATH=/tmp/s25/wt_old python -m geomono synth --out $d --frames 150 --seed $seed --sequence > /dev/null 2>&1); fi
    geomono run $d --out ${d}run --calib $d/calib/000000.txt --quiet > /dev/null 2>&1
    echo "== renderer $r seed $seed"
    (cd /work/main && python bench/smoothing.py --synth $d --run ${d}run 2>/dev/null | grep -E "^\| (raw|Kalman) " )
  done
done
