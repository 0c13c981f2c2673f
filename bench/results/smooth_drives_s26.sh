# five synth --sequence drives, drive model before (commit 7855435, in a worktree) and after (submitted code),
# each run and scored by the submitted code
cd /tmp/s26
git -C /work/main worktree add -f /tmp/s26/wt_old 7855435 -q 2>/dev/null
for seed in 2 5 7 11 13; do
  for r in new old; do
    d=/tmp/s26/drv_${r}_$seed; rm -rf $d ${d}run
    if [ $r = new ]; then (cd /work/main && python -m geomono synth --out $d --frames 150 --seed $seed --sequence > /dev/null 2>&1)
    else (cd /tmp/s26/wt_old && PYTHONPATH=/tmp/s26/wt_old python -m geomono synth --out $d --frames 150 --seed $seed --sequence > /dev/null 2>&1); fi
    (cd /work/main && python -m geomono run $d --out ${d}run --calib $d/calib/000000.txt --quiet > /dev/null 2>&1)
    echo "== drive model $r seed $seed"
    (cd /work/main && python bench/smoothing.py --synth $d --run ${d}run 2>/dev/null | grep -E "truth std|^\| (raw|Kalman|Kalman \+ look-ahead) " )
  done
done
git -C /work/main worktree remove --force /tmp/s26/wt_old
