import threading

import numpy as np
import pytest

from geomono.background import OverlayWriter, Prefetch


def test_prefetch_keeps_the_order_threaded_and_direct():
    assert list(Prefetch(lambda: iter(range(50)), threaded=True, maxsize=2)) == list(range(50))
    assert list(Prefetch(lambda: (i for i in range(50)), threaded=False)) == list(range(50))


def test_prefetch_raises_the_producers_error_in_the_consumer_after_the_items_before_it():
    def items():
        yield 1
        yield 2
        raise ValueError("frame 3 is unreadable")

    got = []
    with pytest.raises(ValueError, match="frame 3 is unreadable"):
        for x in Prefetch(items, threaded=True):
            got.append(x)
    assert got == [1, 2]


def test_prefetch_close_stops_a_blocked_producer_and_closes_its_generator():
    closed = threading.Event()

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()

    frames = Prefetch(endless, threaded=True, maxsize=2)
    it = iter(frames)
    assert [next(it), next(it), next(it)] == [0, 1, 2]
    frames.close()  # the producer waits on a full queue: close must wake it, and it closes the generator
    assert closed.wait(5.0)
    assert not frames._thread.is_alive()


def test_overlay_writer_gives_the_same_video_threaded_or_not_and_reports_encoding_errors(tmp_path):
    import av

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(6)]
    record = {"valid": False, "reason": "test", "pitch_deg": None, "roll_deg": None, "horizon": None}
    sizes = {}
    for threaded in (True, False):
        path = tmp_path / f"overlay_{threaded}.mp4"
        w = OverlayWriter(path, fps=10.0, width_px=64, note="intrinsics assumed", threaded=threaded)
        for im in images:
            w.write(im, record, None, None)
        w.close()
        with av.open(str(path)) as c:
            frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
        sizes[threaded] = (len(frames), frames[0].shape)
        if threaded:
            first = frames
        else:
            assert all(np.array_equal(a, b) for a, b in zip(first, frames))
    assert sizes[True] == sizes[False] == (6, (48, 64, 3))  # narrowed to width_px, the aspect kept

    class Broken(OverlayWriter):
        def _draw_and_encode(self, image, record, objects, intr, cam_offset_m):
            raise RuntimeError("encoder gone")

    w = Broken(tmp_path / "broken.mp4", fps=10.0, threaded=True)
    w.write(images[0], record, None, None)
    with pytest.raises(RuntimeError, match="encoder gone"):
        w.close()


def test_frames_wider_than_the_encoder_takes_are_scaled_down_to_it(tmp_path, capsys):
    import av

    from geomono.video import MAX_VIDEO_SIDE_PX

    record = {"valid": False, "reason": "test", "pitch_deg": None, "roll_deg": None, "horizon": None}
    w = OverlayWriter(tmp_path / "wide.mp4", fps=5.0, threaded=False)
    for _ in range(2):  # a 16500 px panorama failed to open the encoder: a traceback (QA, session 22)
        w.write(np.zeros((64, MAX_VIDEO_SIDE_PX + 116, 3), np.uint8), record, None, None)
    w.close()
    with av.open(str(tmp_path / "wide.mp4")) as c:
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    assert len(frames) == 2 and frames[0].shape[1] == MAX_VIDEO_SIDE_PX
    assert capsys.readouterr().err.count("exceed the video encoder's 16384 px a side") == 1


def test_a_wake_up_lost_to_a_ctrl_c_does_not_hang_the_overlay_writer(tmp_path):
    import threading
    import time

    # QA (session 23): a Ctrl-C inside queue.put can leave a stale waiter in the queue's condition, which then
    # takes close()'s wake-up; the drawing thread waited for ever, and so did close(). Made here by hand.
    w = OverlayWriter(tmp_path / "o.mp4", fps=5.0, threaded=True)
    deadline = time.monotonic() + 5.0
    while not w._queue.not_empty._waiters and time.monotonic() < deadline:  # the thread waits for a job
        time.sleep(0.01)
    stale = threading.Lock()
    stale.acquire()
    w._queue.not_empty._waiters.appendleft(stale)  # first in line: the next notify releases it, not the thread
    closer = threading.Thread(target=w.close, daemon=True)
    closer.start()
    closer.join(timeout=10.0)
    assert not closer.is_alive(), "close() hangs on the lost wake-up"
