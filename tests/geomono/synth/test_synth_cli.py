import pytest


@pytest.mark.parametrize(
    "args, message",
    [
        (["--frames", "0"], "--frames must be in [1, 1000000]"),
        # KITTI's six-digit stems; a drive laid out for 1e8 frames ended in a MemoryError traceback (QA, session 29)
        (["--frames", "100000000", "--sequence"], "--frames must be in [1, 1000000]"),
        (["--frames", "1", "--sigma-deg", "-1"], "--sigma-deg must be in [0, 20]"),
        (["--frames", "1", "--sigma-deg", "1e6"], "--sigma-deg must be in [0, 20]"),
        (["--frames", "1", "--width", "100000", "--height", "100000"], "at most 8192x8192"),
        (["--frames", "1", "--width", "8"], "at least 16x16"),
        (["--frames", "1", "--p2", "1,2,3"], "--p2"),
        # a skewed camera: the renderer has no skew, so its calib would disagree with its images
        (["--frames", "1", "--p2", "700,5,600,45,0,700,180,0,0,0,1,0"], "--p2: intrinsics: skewed cameras"),
        # a focal length no camera has at the frame's size (named by its flag, session 26)
        (["--frames", "1", "--p2", "0.5,0,600,0,0,0.5,180,0,0,0,1,0"], "--p2: intrinsics: fx=0.5 px is no pinhole"),
        (["--frames", "1", "--cam-height-m", "0"], "--cam-height-m"),
        # the road is laid out for the whole drive: at 1e-6 fps it needed 8.6 TiB (QA, session 23)
        (["--frames", "2", "--sequence", "--fps", "1e-6"], "--fps must be in [1, 1000]"),
        # independent frames have no rate: it was validated and ignored (QA, session 29)
        (["--frames", "2", "--fps", "20"], "--fps is the frame rate of a --sequence drive"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(cli, tmp_path, args, message):
    r = cli("synth", "--out", tmp_path / "o", "--seed", "1", *args)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr


def test_synth_cli_writes_a_kitti_root(cli, tmp_path):
    r = cli("synth", "--out", tmp_path / "o", "--frames", "2", "--seed", "4", "--sigma-deg", "0.5")
    assert r.returncode == 0, r.stderr
    assert "wrote 2 frames" in r.stdout
    for sub in ("image_2", "calib", "label_2", "label_level"):
        assert len(list((tmp_path / "o" / sub).iterdir())) == 2
    assert (tmp_path / "o" / "attitude.csv").read_text().startswith("frame,pitch_deg,roll_deg\n000000,")


def test_existing_output_needs_overwrite(cli, tmp_path):
    out = tmp_path / "o"
    assert cli("synth", "--out", out, "--frames", "2", "--seed", "1").returncode == 0
    r = cli("synth", "--out", out, "--frames", "1", "--seed", "1")
    assert r.returncode == 1 and "--overwrite" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = cli("synth", "--out", out, "--frames", "1", "--seed", "1", "--overwrite")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (out / "image_2").iterdir()) == ["000000.png"]


def test_a_users_files_or_a_file_where_a_folder_goes_are_refused_before_anything_is_made(tmp_path):
    # QA (session 27): a video.mp4 or poses.txt beside empty folders was replaced without --overwrite; an image_2
    # file or an attitude.csv folder was a bare errno (the second after making the KITTI folders)
    from geomono.errors import InputError
    from geomono.synth import prepare_output

    user = tmp_path / "user"
    user.mkdir()
    (user / "video.mp4").write_bytes(b"my clip")
    with pytest.raises(InputError, match=r"video.mp4: exists and would be replaced; .* --overwrite"):
        prepare_output(user, overwrite=False)
    prepare_output(user, overwrite=True)
    assert not (user / "video.mp4").exists() and (user / "image_2").is_dir()
    for name, make, says in (("image_2", "write_text", "is a file"), ("attitude.csv", "mkdir", "is a folder")):
        out = tmp_path / name.replace(".", "_")
        out.mkdir()
        getattr(out / name, make)(*([""] if make == "write_text" else []))
        with pytest.raises(InputError, match=f"{name}: {says}"):
            prepare_output(out, overwrite=True)
        assert sorted(p.name for p in out.iterdir()) == [name]  # nothing made


def test_an_interrupted_frame_leaves_none_of_its_files(tmp_path, monkeypatch):
    # QA (session 27): a Ctrl-C while the image was written left it without its calib and labels
    from geomono import synth
    from geomono.synth import prepare_output, write_frame

    prepare_output(tmp_path, overwrite=False)
    frame = synth.synth_frame(synth.SynthConfig(effects=False), 0, 0)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(synth, "write_labels", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_frame(tmp_path, "000000", frame, {})
    assert [p for sub in ("image_2", "calib", "label_2", "label_level") for p in (tmp_path / sub).iterdir()] == []


def test_a_sequence_interrupted_in_the_video_encoder_leaves_no_frame_without_its_rows(tmp_path, monkeypatch):
    # QA (session 29): a Ctrl-C in video.write (the slow step, after the frame's files) left 70 images beside 69
    # attitude.csv rows, and detect --attitude gt then refused the root
    from geomono import synth
    from geomono.video import VideoWriter

    calls = []
    real = VideoWriter.write

    def interrupted(self, image):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real(self, image)

    monkeypatch.setattr(VideoWriter, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        synth.write_dataset(tmp_path / "seq", 5, 1, synth.SynthConfig(effects=False), sequence=True, preview=False)
    out = tmp_path / "seq"
    assert sorted(p.stem for p in (out / "image_2").iterdir()) == ["000000", "000001"]
    for sub in ("calib", "label_2", "label_level"):
        assert sorted(p.stem for p in (out / sub).iterdir()) == ["000000", "000001"]
    assert len((out / "attitude.csv").read_text().splitlines()) == 3  # the header and two rows
    assert (
        len((out / "poses.txt").read_text().splitlines()) == 2
        and len((out / "times.txt").read_text().splitlines()) == 2
    )


def test_a_terminated_sequence_keeps_files_that_agree(tmp_path):
    # QA (session 25): after SIGTERM, poses.txt and times.txt were empty (never flushed) and video.mp4 unreadable
    # (no moov atom); now the frames in attitude.csv have their poses, times and video frames
    import cv2
    from conftest import terminate_after_rows

    out = tmp_path / "seq"
    args = ("synth", "--out", out, "--frames", 300, "--seed", 5, "--sequence")
    assert terminate_after_rows(args, out / "attitude.csv", 12) == 143  # 128 + SIGTERM
    rows = len((out / "attitude.csv").read_text().splitlines()) - 1
    poses = len((out / "poses.txt").read_text().splitlines())
    times = len((out / "times.txt").read_text().splitlines())
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    frames = 0
    while cap.read()[0]:
        frames += 1
    assert 12 <= rows < 300 and rows <= poses == times <= rows + 1 and rows <= frames <= rows + 1


def test_a_size_that_puts_the_principal_point_outside_is_warned_of(tmp_path, capsys):
    # QA (session 25): --width 320 --height 240 kept KITTI's P2, its principal point at (610, 173), without a word
    from geomono.cli import main

    assert main(["synth", "--out", str(tmp_path / "s"), "--frames", "1", "--seed", "0", "--width", "320",
                 "--height", "240"]) == 0  # fmt: skip
    assert "the principal point (609.559, 172.854) lies outside the 320x240 px image" in capsys.readouterr().err
