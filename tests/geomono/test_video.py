import os
import shutil
from fractions import Fraction

import cv2
import numpy as np
import pytest

from geomono.errors import InputError, VideoError
from geomono.video import KittiSequenceSource, VideoSource, VideoWriter, letterbox, open_source

CLIP = ("udacity_lanelines_p1", "test_videos", "solidWhiteRight.mp4")


def test_real_clip_decodes_every_frame_with_container_times(dashcam_root):
    src = open_source(dashcam_root.joinpath(*CLIP))
    assert isinstance(src, VideoSource) and src.fps == pytest.approx(25.0)
    frames = list(src.frames())
    assert len(frames) == 221 and src.report().frames_failed == 0
    assert frames[0].image.shape == (540, 960, 3) and frames[0].image.dtype == np.uint8
    assert [f.index for f in frames] == list(range(221))
    t = np.array([f.t_s for f in frames])
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.04)
    assert frames[7].name == "000007"


def test_selection_start_stride_max_frames(dashcam_root):
    src = open_source(dashcam_root.joinpath(*CLIP))
    frames = list(src.frames(start=10, stride=3, max_frames=5))
    assert [f.index for f in frames] == [10, 13, 16, 19, 22]
    assert frames[1].t_s == pytest.approx(13 * 0.04)
    assert src.estimated_count(10, 3, 5) == 5 and src.estimated_count(10, 3) == 71
    with pytest.raises(InputError):
        list(src.frames(stride=0))


def test_truncated_clip_yields_what_decodes_and_reports_the_rest(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    data = clip.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    src = open_source(cut)
    frames = list(src.frames())
    rep = src.report()
    assert 50 < len(frames) < 200
    assert rep.frames_read == len(frames)
    assert rep.frames_failed == 221 - len(frames)
    assert any("221" in e for e in rep.errors)
    # the frames that did decode are the original's
    full = next(iter(open_source(clip).frames(start=len(frames) // 2, max_frames=1)))
    assert np.array_equal(frames[len(frames) // 2].image, full.image)
    # a file cut inside its header cannot be opened at all: one clear error
    head = tmp_path / "head.mp4"
    head.write_bytes(data[:2000])
    with pytest.raises(VideoError, match="cannot open video"):
        open_source(head)


def _write_timed_video(path, times_ms) -> None:
    """A 25 fps mpeg4 video of 64x48 frames at the given presentation times, ms."""
    import av

    with av.open(str(path), mode="w") as c:
        s = c.add_stream("mpeg4", rate=25)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.codec_context.time_base = Fraction(1, 1000)
        for k, t in enumerate(times_ms):
            f = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 30 * k % 256, np.uint8), format="bgr24")
            f.pts, f.time_base = t, Fraction(1, 1000)
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def test_times_come_from_the_container_not_the_frame_count(tmp_path):
    path = tmp_path / "vfr.mkv"
    times_ms = [0, 40, 80, 213, 251, 1009, 1040]  # off the 25 fps grid from the fourth frame on
    _write_timed_video(path, times_ms)
    frames = list(open_source(path).frames())
    assert [f.index for f in frames] == list(range(7))  # variable rate: numbered in order
    assert [f.t_s for f in frames] == pytest.approx([t / 1000 for t in times_ms], abs=1e-3)


def test_a_variable_rate_matroska_file_announces_about_its_frame_count(tmp_path):
    # Matroska gives no frame count: it came from the duration at the nominal rate (25 here), so 60 frames 40-120 ms
    # apart announced 120 and the progress bar stopped at half
    path = tmp_path / "vfr.mkv"
    gaps_ms = np.random.default_rng(0).choice([40, 80, 120], 59)
    _write_timed_video(path, np.r_[0, np.cumsum(gaps_ms)].tolist())
    src = open_source(path)
    assert len(list(src.frames())) == 60
    assert abs(src.report().frames_expected - 60) <= 2, src.report()
    assert src.report().frames_failed == 0 and not src.report().errors


def test_a_long_constant_rate_matroska_file_announces_its_exact_frame_count(tmp_path):
    # at 29.97 fps in milliseconds the first frames' mean rate is 29.9715: counted at it, 25000 frames announced
    # 25001 and one read as missing ("truncated or corrupt"); on its grid the nominal rate counts
    import av

    path = tmp_path / "ntsc.mkv"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=Fraction(30000, 1001))
        stream.width, stream.height, stream.pix_fmt = 16, 16, "yuv420p"
        for i in range(25000):
            frame = av.VideoFrame.from_ndarray(np.full((16, 16, 3), i % 200, np.uint8), format="bgr24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    src = open_source(path)
    assert sum(1 for _ in src.frames()) == 25000
    assert src.report().frames_expected == 25000 and src.report().frames_failed == 0, src.report()


@pytest.mark.parametrize("suffix", [".mkv", ".mp4"])
def test_frames_missing_from_a_constant_rate_video_leave_their_numbers_out(tmp_path, suffix):
    # (an mp4's average rate is frames over duration, which the gaps pull off the grid: its nominal rate counts)
    path = tmp_path / f"gaps{suffix}"
    numbers = [0, 1, 2, 5, 6, 25, 26]  # at 25 fps: frames 3, 4 and 7-24 were dropped when it was recorded
    _write_timed_video(path, [40 * n for n in numbers])
    src = open_source(path)
    frames = list(src.frames())
    assert [f.index for f in frames] == numbers and [f.name for f in frames][-1] == "000026"
    # dropped when recorded, not missing from the file (QA, session 23: the mkv read "decoded 7 of the 27 frames
    # the container announces (truncated or corrupt file)", 20 frames failed to decode)
    assert src.report().frames_failed == 0 and not src.report().errors
    assert [f.index for f in open_source(path).frames(start=5, stride=1)] == [5, 6, 25, 26]


@pytest.mark.parametrize("suffix", [".mkv", ".mp4"])
def test_one_frame_off_the_grid_does_not_multiply_the_frame_numbers(tmp_path, suffix):
    from geomono.video import FRAME_NUMBERING, FRAME_NUMBERING_OWN_GRID

    path = tmp_path / f"early{suffix}"
    times_ms = [40 * k for k in range(20)]
    times_ms[10] = 380  # half a frame early: the mp4's guessed rate is 50, and its frames were numbered 0, 2, 4, ...
    _write_timed_video(path, times_ms)
    src = open_source(path)
    frames = list(src.frames())
    assert [f.index for f in frames] == list(range(20))  # on the 25 fps grid to frame 9, then off it: in order
    assert [f.t_s for f in frames] == pytest.approx([t / 1000 for t in times_ms], abs=1e-3)
    assert src.frame_numbering == (FRAME_NUMBERING_OWN_GRID if suffix == ".mp4" else FRAME_NUMBERING)


def test_image_folder_reports_an_unreadable_image(tmp_path):
    for k in range(4):
        cv2.imwrite(str(tmp_path / f"img_{k:02d}.png"), np.full((20, 30, 3), 40 * k, np.uint8))
    (tmp_path / "img_02.png").write_bytes(b"broken")
    src = open_source(tmp_path, fps=5.0)
    frames = list(src.frames())
    assert [(f.index, f.t_s, f.name) for f in frames] == [(0, 0.0, "img_00"), (1, 0.2, "img_01"), (3, 0.6, "img_03")]
    rep = src.report()
    assert rep.frames_failed == 1 and "img_02.png" in rep.errors[0]
    assert int(frames[2].image[0, 0, 0]) == 120


def test_kitti_sequence_folder_takes_frame_numbers_and_times_txt(odometry_root, tmp_path):
    seq = odometry_root / "sequences" / "06"
    src = open_source(seq)
    assert isinstance(src, KittiSequenceSource)
    frames = list(src.frames())
    times = np.loadtxt(seq / "times.txt")
    assert [f.index for f in frames] == [12, 13, 14, 17]
    assert [f.t_s for f in frames] == pytest.approx(times[[12, 13, 14, 17]])
    assert frames[0].image.shape == (370, 1226, 3)
    assert [f.index for f in src.frames(start=13, stride=2)] == [13, 17]
    # grey image_0 only
    grey = tmp_path / "seq"
    (grey / "image_0").mkdir(parents=True)
    shutil.copy(seq / "times.txt", grey / "times.txt")
    for p in (seq / "image_0").iterdir():
        shutil.copy(p, grey / "image_0" / p.name)
    frames = list(open_source(grey).frames())
    assert [f.index for f in frames] == [435, 436] and frames[0].image.shape[2] == 3
    assert open_source(grey).camera == 0 and src.camera == 2  # whose P<N> gives run its camera's offset
    # times that do not increase: the frame rate was infinite and the overlay raised OverflowError
    (grey / "times.txt").write_text("0.0\n" * 500)
    with pytest.raises(InputError, match="the times must increase"):
        open_source(grey)
    # QA (session 36): a blank or comment line inside was skipped, so every later image took the next line's
    # time; a time earlier than the one before and an empty file were taken (calibrate refused all of them)
    good = "".join(f"{0.1 * i:.6f}\n" for i in range(500))
    for text, needle in [
        (good.replace("0.200000\n", "\n0.200000\n"), r"times.txt:3: expected one time in seconds, got 0"),
        (good.replace("0.200000\n", "# x\n0.200000\n"), r"times.txt:3: expected one time in seconds, got 2"),
        (good.replace("0.200000\n", "0.050000\n"), r"times.txt:3: time 0.05 s is earlier"),
        ("", "times file is empty"),
    ]:
        (grey / "times.txt").write_text(text)
        with pytest.raises(InputError, match=needle):
            open_source(grey)
    (grey / "times.txt").write_text(good + "\n\n")  # blank lines at the end are no line of an image
    assert len(open_source(grey).times_s) == 500


def test_bad_inputs_are_clear_errors(tmp_path):
    with pytest.raises(InputError, match="no such"):
        open_source(tmp_path / "nothing.mp4")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not a video"):
        open_source(tmp_path / "notes.txt")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        open_source(empty)


def test_fragmented_writer_output_survives_a_killed_process(tmp_path):
    import os
    import subprocess
    import sys

    import av

    from tests.conftest import REPO_ROOT

    path = tmp_path / "frag.mp4"
    code = (
        "import os, numpy as np\n"
        "from geomono.video import VideoWriter\n"
        f"w = VideoWriter({str(path)!r}, fps=10, fragmented=True)\n"
        "for i in range(45): w.write(np.full((48, 64, 3), i * 5, np.uint8))\n"
        "os._exit(0)\n"  # no close(): as if killed
    )
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=60)
    with av.open(str(path)) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert 20 <= n <= 45  # everything up to the last complete one-second fragment


def test_corrupt_bytes_inside_the_clip_are_reported_not_raised(dashcam_root, tmp_path):
    data = bytearray(dashcam_root.joinpath(*CLIP).read_bytes())
    rng = np.random.default_rng(0)
    for pos in rng.integers(200_000, len(data) - 1000, 40):
        data[pos : pos + 500] = rng.integers(0, 255, 500, dtype=np.uint8).tobytes()
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(bytes(data))
    src = open_source(bad)
    frames = [(f.index, f.t_s, f.name) for f in src.frames()]
    rep = src.report()
    assert rep.frames_failed >= 1 and len(frames) + rep.frames_failed == 221
    assert "could not be decoded" in rep.errors[0]
    # a lost frame leaves its number out: later frames keep their numbers in the video (the clip is 25 fps)
    assert all(index == round(t_s * 25.0) and name == f"{index:06d}" for index, t_s, name in frames)
    assert frames[-1][0] == 220 and len(set(range(221)) - {f[0] for f in frames}) == rep.frames_failed


def test_letterbox_keeps_the_aspect_ratio_and_centres_on_black():
    tall = np.full((100, 50, 3), 200, np.uint8)  # 1:2 into 80x40: 20x40 in the middle
    out = letterbox(tall, 80, 40)
    assert out.shape == (40, 80, 3) and out.dtype == np.uint8
    cols = np.flatnonzero(out[:, :, 0].max(axis=0))
    assert cols[0] == 30 and cols[-1] == 49 and (out[:, 30:50] == 200).all()
    wide = np.full((20, 160, 3), 90, np.uint8)  # 8:1 into 80x40: 80x10, bars above and below
    rows = np.flatnonzero(letterbox(wide, 80, 40)[:, :, 0].max(axis=1))
    assert rows[0] == 15 and rows[-1] == 24
    same = np.random.default_rng(0).integers(0, 255, (40, 80, 3), dtype=np.uint8)
    assert np.array_equal(letterbox(same, 80, 40), same)


def test_writer_fits_frames_of_another_size_only_when_asked(tmp_path):
    import av

    small, big = np.full((48, 64, 3), 60, np.uint8), np.full((90, 160, 3), 180, np.uint8)
    with VideoWriter(tmp_path / "strict.mp4", fps=10) as w:
        w.write(small)
        with pytest.raises(VideoError, match="frame size 160x90 differs from the first frame's"):
            w.write(big)
    with VideoWriter(tmp_path / "fit.mp4", fps=10, fit=True) as w:
        for image in (small, big, small):
            w.write(image)
        assert w.frames_written == 3
    with av.open(str(tmp_path / "fit.mp4")) as c:
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    assert [f.shape for f in frames] == [(48, 64, 3)] * 3
    # 160x90 into 64x48: 64x36 between black bars of 6 rows
    assert frames[1][:4].max() < 30 and abs(int(frames[1][24, 32, 0]) - 180) < 12


def test_a_truncated_matroska_file_reports_its_missing_frames(tmp_path):
    # Matroska gives no frame count and no stream duration: a half file read as complete ("0 failed to decode")
    path = tmp_path / "clip.mkv"
    _write_mpeg4(path, [np.full((48, 64, 3), 5 * i, np.uint8) for i in range(40)])
    whole = open_source(path)
    assert len(list(whole.frames())) == 40 and whole.report().frames_expected == 40
    assert whole.report().frames_failed == 0
    half = tmp_path / "half.mkv"
    half.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    src = open_source(half)
    n = len(list(src.frames()))
    assert 0 < n < 40 and src.report().frames_expected == 40 and src.report().frames_failed == 40 - n


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs")
def test_the_encoded_bytes_do_not_depend_on_the_cpus_the_process_may_use(tmp_path):
    # QA (session 25): libx264 chose its threads from the CPUs, so `synth --sequence`'s video.mp4 differed under
    # taskset -c 0 (decoded pixels up to 50 grey levels apart): "same seed, same bytes" failed across machines
    import subprocess
    import sys

    script = (
        "import sys, numpy as np\n"
        "from geomono.video import VideoWriter\n"
        "rng = np.random.default_rng(0)\n"
        "with VideoWriter(sys.argv[1], 10) as w:\n"
        "    for _ in range(5):\n"
        "        w.write(rng.integers(0, 255, (376, 1242, 3), dtype=np.uint8))\n"
    )
    one_cpu = sorted(os.sched_getaffinity(0))[:1]
    for name, cpus in (("all.mp4", None), ("one.mp4", one_cpu)):
        setaffinity = None if cpus is None else (lambda c=cpus: os.sched_setaffinity(0, c))
        subprocess.run([sys.executable, "-c", script, str(tmp_path / name)], check=True, preexec_fn=setaffinity)
    assert (tmp_path / "all.mp4").read_bytes() == (tmp_path / "one.mp4").read_bytes()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_writer_on_a_full_disk_raises_and_closes_without_crashing(tmp_path):
    # QA (session 25): after a write failed with ENOSPC, close() flushed the encoder into the broken container and
    # the interpreter died of SIGSEGV (geomono run on a full disk: exit 139, no summary); in a subprocess here
    import subprocess
    import sys

    (tmp_path / "full.mp4").symlink_to("/dev/full")
    script = (
        "import sys, numpy as np\n"
        "from geomono.video import VideoWriter\n"
        "w = VideoWriter(sys.argv[1], 25, fragmented=True, preset='ultrafast')\n"
        "img = np.random.default_rng(0).integers(0, 255, (540, 960, 3), dtype=np.uint8)\n"
        "try:\n"
        "    for _ in range(60):\n"
        "        w.write(img)\n"
        "except OSError as exc:\n"
        "    print('raised', exc.errno)\n"
        "w.close()\n"
        "print('closed')\n"
    )
    res = subprocess.run([sys.executable, "-c", script, str(tmp_path / "full.mp4")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-500:]
    assert res.stdout.split() == ["raised", "28", "closed"]


def test_a_videos_display_matrix_turns_its_frames_upright(tmp_path):
    # QA (session 25): a phone's portrait recording (stored turned, with an mp4 display matrix) was read sideways:
    # valid, and meaningless angles
    import struct

    import av

    upright = np.zeros((64, 96, 3), np.uint8)
    upright[:, :48] = 220  # bright left half
    stored = cv2.rotate(upright, cv2.ROTATE_90_CLOCKWISE)
    path = tmp_path / "rot.mp4"
    out = av.open(str(path), "w")
    s = out.add_stream("libx264", rate=10)
    s.width, s.height, s.pix_fmt = 64, 96, "yuv420p"
    for _ in range(3):
        for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(stored), format="bgr24")):
            out.mux(p)
    for p in s.encode():
        out.mux(p)
    out.close()
    data = bytearray(path.read_bytes())
    i = data.find(b"tkhd")  # version 0: the matrix after flags, times, track id, duration, layer... volume
    at = i + 4 + 4 + 8 + 4 + 4 + 4 + 8 + 2 + 2 + 2 + 2
    data[at : at + 36] = struct.pack(">9i", 0, -65536, 0, 65536, 0, 0, 0, 0, 0x40000000)  # turn back 90 deg
    path.write_bytes(bytes(data))
    frames = list(open_source(path).frames())
    assert len(frames) == 3 and frames[0].image.shape == (64, 96, 3)
    assert frames[0].image[:, :40].mean() > 150 and frames[0].image[:, 56:].mean() < 60


def test_an_mkv_whose_audio_outlasts_its_video_is_not_truncated(tmp_path):
    # QA (session 25): the frames expected came from the container's duration (the longest track): 2 s of video
    # under 3 s of audio read as "truncated or corrupt", 25 frames failed
    import av

    path = tmp_path / "av.mkv"
    out = av.open(str(path), "w")
    v = out.add_stream("libx264", rate=25)
    v.width, v.height, v.pix_fmt = 96, 64, "yuv420p"
    a = out.add_stream("aac", rate=44100)
    for i in range(50):
        frame = av.VideoFrame.from_ndarray(np.full((64, 96, 3), i * 4, np.uint8), format="bgr24")
        for p in v.encode(frame):
            out.mux(p)
    for p in v.encode():
        out.mux(p)
    for i in range(int(3.0 * 44100 / 1024)):
        fr = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        fr.sample_rate, fr.pts = 44100, i * 1024
        for p in a.encode(fr):
            out.mux(p)
    for p in a.encode():
        out.mux(p)
    out.close()
    source = open_source(path)
    assert sum(1 for _ in source.frames()) == 50
    report = source.report()
    assert report.frames_expected == 50 and report.frames_failed == 0, report


def test_a_damaged_video_decodes_to_the_same_frames_every_time(dashcam_root, tmp_path):
    # QA (session 25): with frame threads the concealment of damaged packets depended on the threads' timing:
    # three decodes of one damaged clip differed from frame 60 on
    import hashlib

    data = bytearray(dashcam_root.joinpath(*CLIP).read_bytes())
    rng = np.random.default_rng(7)
    for at in rng.integers(len(data) // 10, len(data) - 200, 40):
        data[at : at + 200] = rng.integers(0, 255, 200, dtype=np.uint8).tobytes()
    path = tmp_path / "damaged.mp4"
    path.write_bytes(bytes(data))

    def digest():
        h = hashlib.sha256()
        for frame in open_source(path).frames():
            h.update(frame.image.tobytes())
        return h.hexdigest()

    assert len({digest() for _ in range(3)}) == 1


def test_a_truncated_videos_missing_frames_count_within_the_selection(dashcam_root, tmp_path):
    # QA (session 25): --max-frames 40 on a truncated copy (23 decodable frames of 221 announced) reported 198
    # failed frames, most of which the run never asked for
    path = tmp_path / "cut.mp4"
    path.write_bytes(dashcam_root.joinpath(*CLIP).read_bytes()[:300_000])
    source = open_source(path)
    assert sum(1 for _ in source.frames(max_frames=40)) == 23
    assert source.report().frames_failed == 40 - 23
    whole = open_source(path)
    assert sum(1 for _ in whole.frames()) == 23 and whole.report().frames_failed == 221 - 23


def test_a_kitti_sequence_with_unpadded_names_runs_in_frame_order(tmp_path):
    # QA (session 25): its frames came in name order (10, 13, 8, 9), and a resume refused the run's own records
    seq = tmp_path / "seq"
    (seq / "image_2").mkdir(parents=True)
    for n in (8, 9, 10, 13):
        cv2.imwrite(str(seq / "image_2" / f"{n}.png"), np.full((20, 30, 3), n, np.uint8))
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(20)))
    assert [f.index for f in KittiSequenceSource(seq).frames()] == [8, 9, 10, 13]


def test_an_anamorphic_video_gives_an_assumed_camera_its_pixel_aspect(tmp_path):
    # QA (session 35): a 720x540 video shown 16:9 (pixels 4:3 as wide as tall) was given fx = fy by --fov-deg, and
    # read pitch 0.8 deg off its square-pixel copy; a calib's or --intrinsics' camera is the user's, as it is
    from geomono.camera import Intrinsics
    from geomono.runner import Camera, with_pixel_aspect

    path = tmp_path / "anamorphic.mp4"
    _write_mpeg4(path, [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(3)], Fraction(4, 3))
    source = VideoSource(path)
    assert source.pixel_aspect == pytest.approx(4 / 3)
    assumed = Camera(Intrinsics.from_fov(60.0, 64, 48), source="from --fov-deg 60")
    camera = with_pixel_aspect(assumed, source, 64, 48)
    assert camera.intr.fy == pytest.approx(camera.intr.fx * 4 / 3) and camera.intr.fx == assumed.intr.fx
    assert camera.source == "from --fov-deg 60, pixels 1.333 times as wide as tall"
    turned = with_pixel_aspect(Camera(Intrinsics.from_fov(60.0, 48, 64)), source, 48, 64)  # by a display matrix
    assert turned.intr.fy == pytest.approx(turned.intr.fx * 3 / 4)
    given = Camera(Intrinsics(700.0, 700.0, 31.5, 23.5, 64, 48))
    assert with_pixel_aspect(given, source, 64, 48) is given
    with VideoWriter(tmp_path / "square.mp4", 10) as w:  # square pixels: the camera as it is
        for _ in range(2):
            w.write(np.zeros((48, 64, 3), np.uint8))
    square = VideoSource(tmp_path / "square.mp4")
    assert square.pixel_aspect == 1.0 and with_pixel_aspect(assumed, square, 64, 48) is assumed


def _write_mpeg4(path, frames, sample_aspect: Fraction | None = None) -> None:
    """A 10 fps MPEG-4 video of ``frames`` ((H, W, 3) uint8 each) by PyAV, with a sample aspect ratio if given."""
    import av

    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        if sample_aspect is not None:
            stream.codec_context.sample_aspect_ratio = sample_aspect
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="bgr24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
