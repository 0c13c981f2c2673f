import json


def test_demo_runs_end_to_end_and_scores_against_truth(cli, tmp_path):
    out = tmp_path / "demo"
    r = cli("demo", "--out", out, "--frames", "6")
    assert r.returncode == 0, r.stderr
    assert "Where to look" in r.stdout and "pitch error vs truth" in r.stdout
    assert "Car AP R40 moderate" in r.stdout  # detection ran with the shipped weights and was scored
    assert len(list((out / "run" / "labels").glob("*.txt"))) == 6
    for name in ("overlay.mp4", "attitude.png", "frames.jsonl", "summary.json"):
        assert (out / "run" / name).is_file(), name
    records = [json.loads(line) for line in (out / "run" / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 6 and sum(r["valid"] for r in records) >= 4
    # The printed errors are real: at most a degree on this clean drive.
    med = [float(line.split("smoothed ")[1].split()[0]) for line in r.stdout.splitlines() if "error vs truth" in line]
    assert len(med) == 2 and all(0 <= m < 1.0 for m in med)


def test_demo_rejects_bad_frames(cli, tmp_path):
    r = cli("demo", "--out", tmp_path / "d", "--frames", "1")
    assert r.returncode == 1 and "frames" in r.stderr and "Traceback" not in r.stderr
