#!/usr/bin/env bash
# The README's roll-prior example: the Udacity still test2 upscaled twice (bilinear), read with --fast, without
# and with --roll-prior-deg 0, beside the original still. The camera: `geomono intrinsics` on the same dataset's
# chessboards, given as --intrinsics (pinhole, no undistortion), doubled for the upscaled image (principal
# point 2 c + 0.5, pixel centres). Session 35.
set -euo pipefail
D=../shared/data/dashcam/udacity_advanced_lane_lines
W=${1:-/tmp/upscaled_still}
mkdir -p "$W"
geomono intrinsics "$D"/camera_cal/*.jpg --pattern 9x6 --out "$W/cam.txt" > /dev/null
python -c "import cv2, sys; i = cv2.imread(sys.argv[1]); cv2.imwrite(sys.argv[2], cv2.resize(i, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR))" \
    "$D/test_images/test2.jpg" "$W/test2_x2.png"
read -r K1 K2 < <(python -c "
from geomono.kitti import intrinsics_from_calib
k = intrinsics_from_calib('$W/cam.txt', 1280, 720)
print(f'{k.fx!r},{k.fy!r},{k.cx!r},{k.cy!r}', f'{2 * k.fx!r},{2 * k.fy!r},{2 * k.cx + 0.5!r},{2 * k.cy + 0.5!r}')")
echo "intrinsics: original $K1; upscaled $K2"
show='import json, sys; r = json.loads(sys.stdin.readline()); print("%-34s pitch %8.4f  roll %8.4f  yaw %8.4f  roll_source %s" % (sys.argv[1], r["pitch_deg"], r["roll_deg"], r["yaw_deg"], r.get("roll_source")))'
geomono attitude "$D/test_images/test2.jpg" --intrinsics "$K1" --fast | python -c "$show" "original, --fast"
geomono attitude "$W/test2_x2.png" --intrinsics "$K2" --fast | python -c "$show" "upscaled x2, --fast"
geomono attitude "$W/test2_x2.png" --intrinsics "$K2" --fast --roll-prior-deg 0 | python -c "$show" "upscaled x2, --fast, roll prior 0"
