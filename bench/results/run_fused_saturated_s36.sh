# run --method fused on the first 30 frames of the dashcam clip, median roll (smoothed, single-frame), and the
# same with --method learned and the default classical path. $1: a checkout (run from it: python -m takes its own tree first), $2: work folder.
V=/work/shared/data/dashcam/udacity_lanelines_p1/test_videos/solidWhiteRight.mp4
for m in classical learned fused; do
  rm -rf "$2/$m"
  (cd "$1" && python -m geomono run "$V" --out "$2/$m" --max-frames 30 --fov-deg 70 --method $m --quiet --no-overlay > /dev/null 2>&1)
  python -c "
import json, statistics, sys
r = [json.loads(l) for l in open('$2/$m/frames.jsonl')]
raw = [x['roll_raw_deg'] for x in r if x['roll_raw_deg'] is not None]
print(f'--method $m: {len(r)} frames, median roll smoothed {statistics.median(x[\"roll_deg\"] for x in r):+.2f} deg, single-frame {statistics.median(raw):+.2f}')
"
done
