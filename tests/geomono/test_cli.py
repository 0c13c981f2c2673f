import shutil

import numpy as np
import pytest

from geomono.cli import main


def test_help_lists_commands(cli):
    res = cli("--help")
    assert res.returncode == 0 and "geomono" in res.stdout
    listed = {line.split()[0] for line in res.stdout.splitlines() if line.startswith("    ") and line.split()}
    expected = {"attitude", "synth", "perturb", "eval", "train", "detect", "export", "run", "compare"}
    assert expected | {"calibrate", "intrinsics", "demo"} <= listed


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 1
    assert "usage" in capsys.readouterr().out


def test_usage_errors_are_one_line_and_exit_1(cli):
    for args in (("eval", "--gt", "x"), ("nosuch",), ("run", "x", "--out", "y", "--stride", "abc")):
        res = cli(*args)
        assert res.returncode == 1, args
        assert len(res.stderr.strip().splitlines()) == 1 and "error" in res.stderr


def test_train_refuses_a_rectify_share_outside_0_1(kitti_object_root, tmp_path, capsys):
    bad_flags = [("--rectify-prob", "1.5"), ("--rectify-sigma-deg", "-1"), ("--lr", "nan"), ("--lr", "-1")]
    # sizes that ran (a 100000 px input for 30 s a step, a crop wider than its image, a 1000-deg tilt)
    bad_flags += [("--input-width", "100000"), ("--crop", "448x192", "--input-width", "64")]
    bad_flags += [("--rectify-sigma-deg", "1000")]
    for bad in bad_flags:
        code = main(["train", "--data", str(kitti_object_root), "--out", str(tmp_path / "run"), *bad])
        err = capsys.readouterr().err
        assert code == 1 and bad[0] in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_train_refuses_an_output_in_its_data_root(tmp_path, capsys):
    # QA (session 35): --out s4/label_2 wrote the checkpoints among the labels, --out s4 into the root
    from geomono.synth import write_dataset

    root = tmp_path / "s4"
    write_dataset(root, 2, seed=0)
    for out, says in ((root / "label_2", "--out lies in the input folder"), (root, "--out is the input root")):
        assert main(["train", "--data", str(root), "--out", str(out), "--epochs", "1", "--batch-size", "1"]) == 1
        assert says in capsys.readouterr().err
    assert sorted(p.name for p in (root / "label_2").iterdir()) == ["000000.txt", "000001.txt"]
    shutil.copytree(root / "label_2", root / "labels_v2")  # a --label-dir of its own is read too (a review)
    args = ["train", "--data", str(root), "--label-dir", "labels_v2", "--out", str(root / "labels_v2" / "run")]
    assert main([*args, "--epochs", "1", "--batch-size", "1"]) == 1
    assert "--out lies in the input folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, least",
    [
        (("attitude", "x.png", "--seed", "-1"), 0),
        (("synth", "--out", "{tmp}/s", "--frames", "2", "--seed", "-1"), 0),
        (("perturb", "{tmp}/d", "--out", "{tmp}/p", "--seed", "-1"), 0),
        (("compare", "{tmp}/d", "--seed", "-1"), 0),
        (("calibrate", "--poses", "p.txt", "--images", "{tmp}/i", "--seed", "-1"), 0),
        (("demo", "--out", "{tmp}/demo", "--seed", "-1"), 0),
        (("train", "--data", "{tmp}/d", "--out", "{tmp}/o", "--seed", "-1"), 0),
        (("detect", "x.png", "--out", "{tmp}/o", "--threads", "-1"), 0),
        (("attitude", "x.png", "--seed", "1.5"), 0),
        # one argparse type (cli.common.positive_int) checks these counts for every command
        (("attitude", "x.png", "--bands", "0"), 1),
        (("attitude", "x.png", "--hypotheses", "0"), 1),
        (("detect", "x.png", "--out", "{tmp}/o", "--bands", "0"), 1),
        (("run", "x.mp4", "--out", "{tmp}/r", "--bands", "-2"), 1),
        (("run", "x.mp4", "--out", "{tmp}/r", "--bands", "two"), 1),
        (("train", "--data", "{tmp}/d", "--out", "{tmp}/o", "--val-every", "0"), 1),
        (("train", "--data", "{tmp}/d", "--out", "{tmp}/o", "--checkpoint-every", "0"), 1),
        (("train", "--data", "{tmp}/d", "--out", "{tmp}/o", "--max-steps", "0"), 1),
        (("train", "--data", "{tmp}/d", "--out", "{tmp}/o", "--workers", "-1"), 0),
    ],
    ids=lambda a: f"{a[0]} {a[-2]} {a[-1]}" if isinstance(a, tuple) else f">={a}",
)
def test_bad_seeds_and_counts_are_one_line_usage_errors(args, least, tmp_path, capsys):
    # numpy's generators refuse negative seeds with a traceback; torch refuses negative thread counts.
    with pytest.raises(SystemExit) as exc:
        main([a.replace("{tmp}", str(tmp_path)) for a in args])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"integer >= {least}" in err and args[-2] in err
    assert not any(tmp_path.iterdir())  # nothing written


def test_a_torch_seed_past_64_bits_is_a_usage_error(tmp_path, capsys):
    # QA (session 29): train --seed 99999999999999999999999 ended in torch's "Overflow when unpacking long long"
    from detector.attitude_train import build_parser

    for seed in (str(2**63), "99999999999999999999999"):
        with pytest.raises(SystemExit) as exc:
            main(["train", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "o"), "--seed", seed])
        assert exc.value.code == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "below 2**63 (a torch seed)" in err
        with pytest.raises(SystemExit):
            build_parser().parse_args(["--seed", seed])
        assert "below 2**63" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_train_val_list_without_val_data_is_refused(tmp_path, capsys):
    # QA (session 29): it was ignored, no validation ran, and nothing said so
    (tmp_path / "d" / "image_2").mkdir(parents=True)
    (tmp_path / "list.txt").write_text("000000\n")
    args = [
        "train",
        "--data",
        str(tmp_path / "d"),
        "--out",
        str(tmp_path / "o"),
        "--val-list",
        str(tmp_path / "list.txt"),
    ]
    assert main(args) == 1
    assert "--val-list needs --val-data" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_out_paths_a_file_for_a_folder_and_the_reverse_are_one_line_errors(cli, tmp_path):
    (tmp_path / "afile").write_text("")
    (tmp_path / "img.png").write_bytes(b"")  # never read: the --out checks come first
    for cmd in (("run", tmp_path / "img.png"), ("detect", tmp_path / "img.png")):
        res = cli(*cmd, "--out", tmp_path / "afile", "--fov-deg", "60")
        assert res.returncode == 1 and "--out must be a folder, and this is a file" in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    res = cli("attitude", tmp_path / "img.png", "--fov-deg", "60", "--out", tmp_path)
    assert res.returncode == 1 and "--out names a file to write, and this is a folder" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    # eval and compare check --json and --plots before their work (they failed after it)
    for cmd in (("eval", "--gt", tmp_path, "--det", tmp_path), ("compare", tmp_path)):
        res = cli(*cmd, "--json", tmp_path)
        assert res.returncode == 1 and "--json names a file to write, and this is a folder" in res.stderr
        res = cli(*cmd, "--plots", tmp_path / "afile")
        assert res.returncode == 1 and "--plots must be a folder, and this is a file" in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
        # under a file: refused before the work (a bare "[Errno 17] File exists" after it)
        res = cli(*cmd, "--json", tmp_path / "afile" / "x.json")
        assert res.returncode == 1 and f"cannot be made: {tmp_path / 'afile'} is a file" in res.stderr, res.stderr
    # QA (session 36): a new name ending in '/' (a folder's) wrote a file without the slash (eval, compare) or
    # ended attitude with a bare "[Errno 21] Is a directory"
    for args in (("eval", "--gt", tmp_path, "--det", tmp_path), ("attitude", tmp_path / "img.png", "--fov-deg", "60")):
        res = cli(*args, "--json" if args[0] == "eval" else "--out", f"{tmp_path / 'new'}/")
        assert res.returncode == 1 and "a name ending in '/' is a folder's" in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "new").exists()
    res = cli("train", "--data", tmp_path, "--out", tmp_path / "afile" / "run")
    assert res.returncode == 1 and f"--out cannot be made: {tmp_path / 'afile'} is a file" in res.stderr
    # QA (session 27): perturb and synth gave a bare "[Errno 20] Not a directory", intrinsics a misleading
    # "[Errno 17] File exists" after the whole calibration
    (tmp_path / "board.png").write_bytes(b"")  # never read: --out is checked first
    for cmd in (("perturb", tmp_path), ("synth", "--frames", "1"), ("intrinsics", tmp_path / "board.png")):
        res = cli(*cmd, "--out", tmp_path / "afile" / "x")
        assert res.returncode == 1 and f"--out cannot be made: {tmp_path / 'afile'} is a file" in res.stderr, cmd
        assert len(res.stderr.strip().splitlines()) == 1


def test_compare_names_the_flag_whose_file_cannot_be_written(tmp_path, monkeypatch, capsys):
    # a full disk after the run said only "[Errno 28] No space left on device", naming no file or flag
    import errno

    import geomono.cli.common as common
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 1, seed=3, overwrite=True)

    def full(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(common, "write_json", full)
    out = tmp_path / "out.json"
    assert main(["compare", str(root), "--methods", "classical", "--quiet", "--json", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"geomono compare: error: {out}: --json cannot be written: No space left on device"]


def test_outputs_that_would_overwrite_inputs_are_refused_before_the_work(cli, tmp_path):
    # QA (session 26): compare --json DATA/attitude.csv wrote JSON over the truth, --plots DATA/image_2 put
    # PNGs among the frames, eval --json over its --frames list
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 1, seed=3, overwrite=True)
    truth = (root / "attitude.csv").read_bytes()
    for flag, path, says in (
        ("--json", root / "attitude.csv", "would overwrite the input"),
        ("--json", root / "calib" / "x.json", "lies in the input folder"),
        ("--plots", root / "image_2", "lies in the input folder"),
        ("--plots", root / "image_2" / "plots", "lies in the input folder"),
    ):
        res = cli("compare", root, "--methods", "classical", "--quiet", flag, path)
        assert res.returncode == 1 and says in res.stderr and not res.stdout, res.stderr
    assert (root / "attitude.csv").read_bytes() == truth and sorted(p.name for p in (root / "image_2").iterdir()) == [
        "000000.png"
    ]
    (tmp_path / "val.txt").write_text("000000\n")
    res = cli(
        "eval",
        "--gt",
        root / "label_2",
        "--det",
        root / "label_2",
        "--frames",
        tmp_path / "val.txt",
        "--json",
        tmp_path / "val.txt",
    )
    assert res.returncode == 1 and "is the --frames list" in res.stderr
    assert (tmp_path / "val.txt").read_text() == "000000\n"


@pytest.mark.parametrize(
    ("base", "group", "changes"),
    [
        (
            ("attitude", "x.png"),
            "classical",
            [
                ("--fast",),
                ("--detector", "fld"),
                ("--downscale", "0.5"),
                ("--bands", "2"),
                ("--seed", "3"),
                ("--hypotheses", "64"),
                ("--preview", "16"),
                ("--roll-prior-deg", "0"),
                ("--roll-prior-std-deg", "2"),
                ("--pitch-prior-deg", "1"),
                ("--pitch-prior-std-deg", "2"),
            ],
        ),
        (
            ("run", "x.mp4", "--out", "o"),
            "classical",
            [("--segments", "fld"), ("--fast",), ("--downscale", "0.5"), ("--bands", "2")],
        ),
        (("run", "x.mp4", "--out", "o"), "detect", [("--weights", "w.pt"), ("--flip-test",)]),
    ],
    ids=lambda a: a if isinstance(a, str) else None,
)
def test_changed_options_names_each_option_of_a_group_given_off_its_default(base, group, changes):
    # attitude --method learned and run refuse the options of a group that would do nothing; each
    # option's own default (from its add_argument) decides whether it was given
    from geomono.cli import build_parser
    from geomono.cli.common import changed_options

    parser = build_parser()
    assert changed_options(parser.parse_args(list(base)), group) == []
    for change in changes:
        assert changed_options(parser.parse_args([*base, *change]), group) == [change[0]]
    both = parser.parse_args([*base, *changes[0], *changes[-1]])
    assert set(changed_options(both, group)) == {changes[0][0], changes[-1][0]}


def test_negative_intrinsics_reach_their_own_check(tmp_path, capsys):
    # argparse took "-700,700,60,50" for an option ("expected one argument"); now the intrinsics' own check
    # names the bad value, and a negative principal point (a crop) is accepted
    import cv2
    import numpy as np

    from geomono.cli import _join_negative_number_lists

    assert _join_negative_number_lists(["attitude", "a.png", "--intrinsics", "-7,7,3,2", "--fast"]) == [
        "attitude",
        "a.png",
        "--intrinsics=-7,7,3,2",
        "--fast",
    ]
    assert _join_negative_number_lists(["--intrinsics", "--fast"]) == ["--intrinsics", "--fast"]
    assert _join_negative_number_lists(["--fov-deg", "-5"]) == ["--fov-deg", "-5"]
    assert _join_negative_number_lists(["--intrin", "-7,7,3,2"]) == ["--intrin=-7,7,3,2"]  # argparse's prefixes
    assert _join_negative_number_lists(["a", "--", "--intrinsics", "-7,7,3,2"]) == [
        "a",
        "--",
        "--intrinsics",
        "-7,7,3,2",
    ]
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.full((60, 80), 9, np.uint8))
    assert main(["attitude", str(image), "--intrinsics", "-700,700,40,30"]) == 1
    assert "focal lengths must be positive, got fx=-700.0" in capsys.readouterr().err
    assert main(["attitude", str(image), "--intrinsics", "700,700,-40,30"]) == 0
    assert '"valid": false' in capsys.readouterr().out


def test_a_ctrl_c_inside_an_import_is_an_interruption_and_a_broken_import_one_line(monkeypatch, capsys):
    import geomono.cli.eval as eval_cli
    from geomono.cli import main

    def interrupted_import(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None  # scipy's, with the interrupt as context

    def broken_import(args):
        raise ImportError("No module named 'shapely'")

    # QA (session 23): a Ctrl-C during scipy's import gave an ImportError traceback and exit 1
    monkeypatch.setattr(eval_cli, "run", interrupted_import)
    assert main(["eval", "--gt", "x", "--det", "y"]) == 130 and "interrupted" in capsys.readouterr().err
    monkeypatch.setattr(eval_cli, "run", broken_import)
    assert main(["eval", "--gt", "x", "--det", "y"]) == 1
    err = capsys.readouterr().err
    assert "a package failed to import (No module named 'shapely')" in err and len(err.strip().splitlines()) == 1

    # QA (session 36): torch's import stopped by a Ctrl-C raised a RuntimeError (its logging half set up), a
    # traceback; an error that is no interruption's still is one
    def torch_import(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("Error calling __set_name__ on 'Field' instance 'log_qname_to_level'")  # noqa: B904

    monkeypatch.setattr(eval_cli, "run", torch_import)
    assert main(["eval", "--gt", "x", "--det", "y"]) == 130 and "interrupted" in capsys.readouterr().err
    monkeypatch.setattr(eval_cli, "run", lambda args: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        main(["eval", "--gt", "x", "--det", "y"])


def test_a_warning_during_a_progress_bar_gets_its_own_line(capsys):
    import io

    from tqdm import tqdm

    from geomono.cli import common

    stream = io.StringIO()
    stream.isatty = lambda: True  # tqdm redraws and clears a terminal's bar
    common._warned.discard("test-bar")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(common.sys, "stderr", stream)
        bar = tqdm(total=3, file=stream, desc="detect")
        bar.update(1)
        common.warn_once("test-bar", "a calib is missing")
        bar.close()
    lines = stream.getvalue().replace("\r", "\n").splitlines()
    assert "geomono: warning: a calib is missing" in lines  # alone on its line, not after the bar's text


def test_an_unknown_flag_is_reported_by_its_commands_parser(capsys):
    # QA (session 25): "geomono: error: unrecognized arguments" where every other usage error names the command
    with pytest.raises(SystemExit) as exc:
        main(["attitude", "x.png", "--bogus"])
    assert exc.value.code == 1
    assert capsys.readouterr().err == (
        "geomono attitude: error: unrecognized arguments: --bogus (see 'geomono attitude --help')\n"
    )


def test_an_unknown_flag_before_the_command_is_the_top_parsers(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--bogus", "attitude", "x.png"])
    assert exc.value.code == 1
    assert capsys.readouterr().err == "geomono: error: unrecognized arguments: --bogus (see 'geomono --help')\n"


@pytest.mark.parametrize(
    "args",
    [
        ["detect", "{tmp}/a.png", "--out", "{tmp}/o", "--threads", "99999999999"],
        ["detect", "{tmp}/a.png", "--out", "{tmp}/o", "--threads", "40000"],
        ["train", "--data", "{tmp}", "--out", "{tmp}/o", "--workers", "5000"],
        ["run", "{tmp}/a.png", "--out", "{tmp}/o", "--workers", "2000"],
    ],
    ids=lambda a: f"{a[0]} {a[-2]} {a[-1]}",
)
def test_thread_and_worker_counts_past_the_bound_are_one_line_usage_errors(args, tmp_path, capsys):
    # QA (session 27): --threads 99999999999 was a traceback from torch, 40000 a segfault in OpenMP
    with pytest.raises(SystemExit) as exc:
        main([a.replace("{tmp}", str(tmp_path)) for a in args])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"{args[-2]}: expected an integer of at most 1024" in err


def test_an_empty_flag_value_is_a_usage_error_not_a_default(cli, kitti_object_root, tmp_path):
    # QA (session 29): `--calib "$CALIB"` with the variable unset fell back to an assumed 70-deg camera (pitch
    # 1.146 for 1.078) with only the generic warning; --mount "" dropped the deviations, --out "" wrote to stdout
    image = kitti_object_root / "image_2" / "000001.png"
    for args in (["--calib", ""], ["--intrinsics", ""], ["--mount", ""], ["--fov-deg", "60", "--out", ""]):
        res = cli("attitude", image, *args)
        assert res.returncode == 1 and f"{args[-2]}: an empty value" in res.stderr and not res.stdout, res.stderr
    res = cli("attitude", "")
    assert res.returncode == 1 and "INPUT: an empty value" in res.stderr


def test_a_closed_stdout_is_said_not_a_traceback(kitti_object_root):
    # QA (session 29): `geomono attitude ... >&-` ended in "'NoneType' object has no attribute 'write'"
    import subprocess
    import sys

    image = kitti_object_root / "image_2" / "000001.png"
    res = subprocess.run(
        [sys.executable, "-m", "geomono", "attitude", str(image), "--fov-deg", "60"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: __import__("os").close(1),
    )
    assert res.returncode == 0 and "standard output is closed" in res.stderr and "Traceback" not in res.stderr


def test_the_last_word_closes_a_bar_still_drawn_first(monkeypatch):
    # the issue checklist audit (session 31): an error raised while a bar is still referenced (its frame kept by the
    # traceback) was printed after the bar's carriage return, on the bar's line
    import io

    from tqdm import tqdm

    import geomono.cli as cli_module

    stream = io.StringIO()
    monkeypatch.setattr(cli_module.sys, "stderr", stream)
    bar = tqdm(total=3, file=stream, desc="detect")
    bar.update(1)
    cli_module._say("geomono detect: error: frame 2 cannot be read")
    assert stream.getvalue().endswith("\ngeomono detect: error: frame 2 cannot be read\n")
    assert bar.disable or bar not in tqdm._instances  # closed


@pytest.mark.parametrize(
    ("raised", "code", "said"),
    [
        ("input", 1, "geomono demo: error: boom"),
        ("os", 1, "geomono demo: error: [Errno 28] No space left on device"),
        ("interrupt", 130, "geomono demo: interrupted"),
    ],
)
def test_main_says_its_last_word_after_closing_a_bar_the_failed_command_still_holds(
    monkeypatch, capsys, raised, code, said
):
    # main's error branches go through _say (the mutation audit of session 31: a branch that printed directly passed)
    import errno
    import sys

    from tqdm import tqdm

    import geomono.cli.demo
    from geomono.errors import InputError

    held = []

    def failing(args):
        held.append(tqdm(total=3, file=sys.stderr, desc="demo"))  # still referenced when main prints
        held[-1].update(1)
        raise {"input": InputError("boom"), "os": OSError(errno.ENOSPC, "No space left on device")}.get(
            raised, KeyboardInterrupt()
        )

    monkeypatch.setattr(geomono.cli.demo, "run", failing)
    assert main(["demo"]) == code
    err = capsys.readouterr().err
    assert err.endswith(f"\n{said}\n"), repr(err[-200:])
    assert "demo:  33%" in err  # the bar was drawn, then closed before the message


@pytest.mark.parametrize(
    "args, what",
    [
        (("calibrate", "--poses", "{d}/poses.txt", "--images", "{d}", "--calib", "{d}"), "calib file"),
        (("run", "{d}", "--out", "{d}/run", "--calib", "{d}"), "calib file"),
        (("detect", "{d}/000000.png", "--out", "{d}/det", "--weights", "{d}"), "weights file"),
        (("export", "--weights", "{d}", "--onnx", "{d}/m.onnx"), "weights file"),
    ],
)
def test_a_folder_given_for_a_file_is_named_a_folder(cli, tmp_path, args, what):
    # QA (session 37): --calib FOLDER read "calib file not found"
    import cv2

    cv2.imwrite(str(tmp_path / "000000.png"), np.zeros((64, 64, 3), np.uint8))  # an image: the folder holds one
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    res = cli(*(a.format(d=tmp_path) for a in args))
    assert res.returncode == 1 and f"{tmp_path}: is a folder, expected a {what}" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
