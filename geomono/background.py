"""Background threads of the video runner: frames decoded ahead, overlay frames drawn and encoded behind.

Both keep the frames' order and hand their thread's exceptions to the caller's thread, so a run's outputs
are the same with and without them (``RunOptions.background_io``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics

#: How often a thread waiting on a queue looks again, s: a Ctrl-C in the middle of a queue operation can lose
#: the wake-up it waits for.
POLL_S = 0.1


def _put_polling(q, item, go_on) -> bool:
    """Put ``item`` on ``q``, looking again every :data:`POLL_S` while ``go_on()``; whether it was put.

    With a timeout: a Ctrl-C inside the other side's queue operation can leave a stale waiter that takes this
    wait's wake-up (the queue's condition is not signal-safe), and the wait then lasted for ever.
    """
    import queue

    while go_on():
        try:
            q.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


def _get_polling(q):
    """The next item of ``q``, looking again every :data:`POLL_S` (a lost wake-up costs no more)."""
    import queue

    while True:
        try:
            return q.get(timeout=POLL_S)
        except queue.Empty:
            continue


class Prefetch:
    """Iterate a generator in a background thread (decoding overlaps the estimator); order is kept.

    Exceptions of the generator are raised in the consuming thread; :meth:`close` stops the thread.
    """

    _END = object()

    def __init__(self, make_iter, threaded: bool = True, maxsize: int = 4) -> None:
        import queue
        import threading

        self._direct = None if threaded else make_iter()
        if self._direct is not None:
            return
        self._queue: queue.Queue = queue.Queue(maxsize)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(make_iter,), daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        return _put_polling(self._queue, item, lambda: not self._stop.is_set())

    def _run(self, make_iter) -> None:
        it = make_iter()
        try:
            for item in it:
                if not self._put(("item", item)):
                    break
            else:
                self._put(("end", None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            self._put(("error", exc))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    def __iter__(self):
        if self._direct is not None:
            yield from self._direct
            return
        while True:
            kind, item = _get_polling(self._queue)
            if kind == "end":
                return
            if kind == "error":
                raise item
            yield item

    def close(self) -> None:
        """Stop the producer and wait for it (the source's container is closed in its thread)."""
        if self._direct is not None:
            self._direct.close()
            return
        self._stop.set()
        self._thread.join()


_WRITERS = object()  # OverlayWriter.write's default: the writer's own camera offset


class OverlayWriter:
    """Draws and encodes the overlay frames in a background thread (frames keep their order).

    Parameters
    ----------
    path : the fragmented mp4 to write (playable up to its last second after a crash).
    fps : frame rate, Hz.
    width_px : width of the video (None: the first frame's); narrower frames are not enlarged. Frames larger
        than the encoder takes (:data:`geomono.video.MAX_VIDEO_SIDE_PX` a side) are scaled down to it, said once.
    note : a line drawn on every frame (such as where assumed intrinsics came from), or None.
    threaded : draw and encode in a background thread; False: in the caller's (the same bytes).
    cam_offset_m : (3,) the image camera's offset from its boxes' frame (KITTI's camera 2, ``K^-1 P2[:, 3]``),
        added to their corners before they are projected; None: the boxes are in the camera's own frame.
    """

    def __init__(
        self,
        path: Path,
        fps: float,
        width_px: int | None = None,
        note: str | None = None,
        threaded: bool = True,
        cam_offset_m=None,
    ) -> None:
        import queue
        import threading

        from geomono.video import VideoWriter

        # fit: a folder of images of several sizes gives one video, each frame letterboxed into the first one's size
        self.writer = VideoWriter(path, fps=fps, fragmented=True, preset="ultrafast", fit=True)
        self.width = width_px
        self.note = note
        self.cam_offset_m = cam_offset_m
        self._error: BaseException | None = None
        self._threaded = threaded
        if self._threaded:
            self._queue: queue.Queue = queue.Queue(4)
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _draw_and_encode(self, image: np.ndarray, record: dict, objects, intr: Intrinsics, cam_offset_m) -> None:
        import cv2

        from geomono.overlay import draw_overlay
        from geomono.video import MAX_VIDEO_SIDE_PX

        frame = draw_overlay(image, record, intr, objects, self.note, cam_offset_m)
        h, w = frame.shape[:2]
        scale = self.width / w if self.width and self.width < w else 1.0
        if max(w, h) * scale > MAX_VIDEO_SIDE_PX:  # the encoder's limit: a larger frame failed to open it
            scale = MAX_VIDEO_SIDE_PX / max(w, h)
            from geomono.cli.common import warn_once

            warn_once(  # above the run's progress bar, not onto it
                f"overlay-too-large:{self.writer.path}",
                f"{self.writer.path}: frames of {w}x{h} px exceed the video encoder's {MAX_VIDEO_SIDE_PX} px a side; "
                "the overlay is scaled down to fit",
            )
        if scale < 1.0:
            size = (
                max(2, min(int(round(w * scale)), MAX_VIDEO_SIDE_PX)),
                max(2, min(int(round(h * scale)), MAX_VIDEO_SIDE_PX)),
            )
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        self.writer.write(frame)

    def _run(self) -> None:
        while True:
            job = _get_polling(self._queue)  # a lost wake-up made close() wait for ever
            if job is None:
                return
            if self._error is None:
                try:
                    self._draw_and_encode(*job)
                except BaseException as exc:  # noqa: BLE001 - re-raised in the runner's thread
                    self._error = exc

    def write(self, image: np.ndarray, record: dict, objects, intr: Intrinsics, cam_offset_m=_WRITERS) -> None:
        """Queue one frame drawn with the intrinsics of its size (raises an earlier encoding error).

        ``cam_offset_m``: the frame's own camera offset (a KITTI root's frames each have theirs); by default
        the writer's.
        """
        if self._error is not None:
            raise self._error
        offset = self.cam_offset_m if cam_offset_m is _WRITERS else cam_offset_m
        if not self._threaded:
            self._draw_and_encode(image, record, objects, intr, offset)
            return
        _put_polling(self._queue, (image, record, objects, intr, offset), self._thread.is_alive)

    def close(self) -> None:
        """Encode what is queued and close the file."""
        if self._threaded:
            _put_polling(self._queue, None, self._thread.is_alive)  # a dead thread is never waited on
            self._thread.join()
        self.writer.close()
        if self._error is not None:
            raise self._error
