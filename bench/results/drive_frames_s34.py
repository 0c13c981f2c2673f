"""Session 34: single frames of the synthetic drives, as ``geomono run`` recorded them before and after the spread.

For each (seed, frame): the truth, the raw estimate, its reported stds and the Kalman filter's error (pitch and
roll, deg) in the records of two runs of ``bash bench/smooth_drives.sh``: BEFORE (session 33's code, stds without the
restarts' spread) and AFTER (this session's). Run from the repository root:

    python bench/results/drive_frames_s34.py /tmp/s33/drv /tmp/s34/drv
"""

import csv
import json
import sys
from pathlib import Path

FRAMES = ((13, 42), (13, 138), (11, 76), (7, 138), (5, 116))

before, after = (Path(p) for p in sys.argv[1:3])
print("seed frame  run     truth p / r      raw p / r        std p / r      Kalman error p / r  status / rejected")
for seed, index in FRAMES:
    truth = list(csv.DictReader(open(after / f"drv_{seed}" / "attitude.csv")))[index]
    tp, tr = float(truth["pitch_deg"]), float(truth["roll_deg"])
    for name, root in (("before", before), ("after", after)):
        with open(root / f"drv_{seed}run" / "frames.jsonl") as f:
            r = [json.loads(line) for line in f][index]
        raw, std = (r["pitch_raw_deg"], r["roll_raw_deg"]), (r["pitch_std_deg"], r["roll_std_deg"])
        err = (r["pitch_deg"] - tp, r["roll_deg"] - tr)
        print(
            f"{seed:4d} {index:5d}  {name:6s}  {tp:+.3f} {tr:+.3f}   {raw[0]:+.3f} {raw[1]:+.3f}"
            f"   {std[0]:.3f} {std[1]:.3f}   {err[0]:+.3f} {err[1]:+.3f}   {r['kalman_status']} {r['kalman_rejected']}"
        )
