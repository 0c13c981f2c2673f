"""Join KITTI object roots into one, renumbered: how set 3 of the perturbation table is made from two synth runs.

    python bench/concat_roots.py --out /tmp/val4 /tmp/val3 /tmp/val4b

Each root's frames (``image_2``, ``calib``, ``label_2``, ``label_level``, ``attitude.csv``; every frame must
have all of them) become ``000000 ...`` in the order of the roots, then of their frame names, as symbolic
links to the originals (nothing is copied); ``attitude.csv`` is written with the new names. The output
folder must not exist.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SUBFOLDERS = (("image_2", ".png"), ("calib", ".txt"), ("label_2", ".txt"), ("label_level", ".txt"))


def concat_roots(roots: list[Path], out: Path) -> int:
    """Link the frames of ``roots`` into ``out`` as one root; the number of frames."""
    if out.exists():
        raise SystemExit(f"{out}: exists (give a new folder)")
    plan = []
    for root in roots:
        rows = (root / "attitude.csv").read_text().splitlines()
        if not rows or rows[0] != "frame,pitch_deg,roll_deg":
            raise SystemExit(f"{root / 'attitude.csv'}: not a geomono synth attitude.csv")
        attitude = {row.split(",", 1)[0]: row.split(",", 1)[1] for row in rows[1:]}
        stems = sorted(p.stem for p in (root / "image_2").glob("*.png"))
        if sorted(attitude) != stems:
            raise SystemExit(f"{root}: attitude.csv and image_2/ name different frames")
        for stem in stems:
            files = [root / sub / f"{stem}{ext}" for sub, ext in SUBFOLDERS]
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                raise SystemExit(f"{root}: frame {stem} lacks {', '.join(missing)}")
            plan.append((files, attitude[stem]))
    for sub, _ in SUBFOLDERS:
        (out / sub).mkdir(parents=True)
    rows = ["frame,pitch_deg,roll_deg"]
    for n, (files, angles) in enumerate(plan):
        new = f"{n:06d}"
        for (sub, ext), f in zip(SUBFOLDERS, files):
            (out / sub / f"{new}{ext}").symlink_to(f.resolve())
        rows.append(f"{new},{angles}")
    (out / "attitude.csv").write_text("\n".join(rows) + "\n")
    return len(plan)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("roots", nargs="+", type=Path, help="KITTI object roots written by geomono synth")
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args(argv)
    n = concat_roots(args.roots, args.out)
    print(f"{n} frames of {len(args.roots)} roots linked into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
