# Five `geomono synth --sequence` drives (seeds 2 5 7 11 13), each run through `geomono run` and scored by
# bench/smoothing.py's drive table (raw, Kalman, look-ahead: RMSE, jitter, lag, rejections).
#   bash bench/smooth_drives.sh [WORK]     (WORK: where the drives and runs go, default /tmp/smooth_drives)
work=${1:-/tmp/smooth_drives}
mkdir -p "$work" && cd "$(dirname "$0")/.."
for seed in 2 5 7 11 13; do
  d=$work/drv_$seed; rm -rf "$d" "${d}run"
  python -m geomono synth --out "$d" --frames 150 --seed $seed --sequence > /dev/null 2>&1
  python -m geomono run "$d" --out "${d}run" --calib "$d/calib/000000.txt" --quiet --no-overlay > /dev/null 2>&1
  echo "== seed $seed"
  python bench/smoothing.py --synth "$d" --run "${d}run" 2>/dev/null | grep -E "truth std|^\| (raw|Kalman|Kalman \+ look-ahead) "
done
