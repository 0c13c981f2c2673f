# The first image of a process pays its one-time start (README, `time_ms`): geomono attitude on the 16 KITTI frames,
# three processes, time_ms per frame in input order (session 36).
#   bash bench/results/first_image_time_s36.sh > bench/results/first_image_time_s36.txt
for run in 1 2 3; do
  python -m geomono attitude ../shared/data/kitti_object/training 2>/dev/null |
    python -c "import json, sys; t = [json.loads(l)['time_ms'] for l in sys.stdin]; print(f'run $run: first {t[0]:.1f} ms, the rest {min(t[1:]):.1f}-{max(t[1:]):.1f} (median {sorted(t[1:])[len(t[1:]) // 2]:.1f})')"
done
