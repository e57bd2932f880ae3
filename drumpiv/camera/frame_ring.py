"""One decoder for the whole pass: frames decoded once, in order, into a ring of slots.

The analyze pass used to let every worker open the video and seek to its own chunk: each
chunk paid a decode from the previous key frame, and the frames at the chunk edges were decoded
twice. Here the main process decodes the selection once, front to back, on a background thread
(OpenCV releases the GIL while it decodes), into a fixed number of frame slots. With worker
processes the slots live in shared memory (:class:`multiprocessing.shared_memory.SharedMemory`)
and a worker reads its chunk's frames in place (:class:`RingRef`), without copying them through a
pipe; a serial run reads the same slots in its own memory. A slot is written again only after
every chunk that reads its frame has finished, so memory is fixed by the number of slots, not by
the length of the video.

Frame ``i`` of the file lives in slot ``i % n_slots``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["FrameRing", "RingRef"]

#: shared-memory blocks this process has attached, by name (a worker attaches once per pass)
_ATTACHED: dict = {}
#: the pass's shared values unpickled in this process, by block name (once per pass)
_SHARED: dict = {}


def _attach(name: str):
    """Attach an existing block without registering it with the resource tracker.

    Python 3.11 registers every attach; a worker's registration would make the tracker unlink
    the block when that worker exits, under the feet of the process that owns it.
    """
    from multiprocessing import resource_tracker, shared_memory

    shm = _ATTACHED.get(name)
    if shm is None:
        register = resource_tracker.register
        resource_tracker.register = lambda *args, **kwargs: None
        try:
            shm = shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = register
        for old in [n for n in _ATTACHED if n != name]:  # an earlier pass's block
            _ATTACHED.pop(old).close()
            _SHARED.pop(old, None)
        _ATTACHED[name] = shm
    return shm


@dataclass(frozen=True)
class RingRef:
    """What a worker needs to read the ring's frames in place (picklable)."""

    name: str
    shape: tuple[int, int]
    dtype: str
    n_slots: int
    shared_len: int = 0  # bytes of the pickled shared values after the slots (0: none)

    def shared(self) -> dict:
        """The values every chunk of the pass shares (:class:`FrameRing`'s ``shared``),
        unpickled once in this process."""
        if not self.shared_len:
            return {}
        got = _SHARED.get(self.name)
        if got is None:
            import pickle

            shm = _attach(self.name)
            start = self.n_slots * int(np.prod(self.shape)) * np.dtype(self.dtype).itemsize
            got = pickle.loads(shm.buf[start:start + self.shared_len])
            _SHARED[self.name] = got
        return got

    def frame(self, index: int) -> np.ndarray:
        """A read-only view of frame ``index`` (valid while its chunk runs)."""
        shm = _attach(self.name)
        arr = np.ndarray((self.n_slots, *self.shape), dtype=self.dtype, buffer=shm.buf)
        view = arr[index % self.n_slots]
        view.flags.writeable = False
        return view


class FrameRing:
    """Frames of one video decoded in order into ``n_slots`` slots.

    Parameters
    ----------
    source : drumpiv.camera.video.FrameSource
        The video; ``source.iter_range(start, stop)`` is read once on a background thread.
    start, stop : int
        Absolute frame indices decoded: ``range(start, stop)``.
    n_slots : int
        Number of frame slots (the memory: ``n_slots`` frames).
    shared : bool
        Put the slots in shared memory, for worker processes (:meth:`ref`).
    shared_values : dict, optional
        Values every chunk of the pass needs (the still reference, the glare mask...), put
        once after the slots with ``shared``: a worker reads them once per pass
        (:meth:`RingRef.shared`) instead of with every chunk. At 720p the damage check's
        reference alone was 1.07 MB pickled, sent and unpickled with each of 100 chunks.

    Notes
    -----
    :meth:`frame` blocks until the frame is decoded; :meth:`release` says that no chunk
    reads frames below an index any more, which lets the decoder reuse their slots. A decode
    error (a truncated file) is raised by the :meth:`frame` call that waits for the missing
    frame; :attr:`n_decoded` tells how far the decoder got.
    """

    def __init__(self, source, start: int, stop: int, n_slots: int, *, shared: bool,
                 shared_values: dict | None = None):
        self.shape = tuple(source.shape)
        self.dtype = np.dtype(source.dtype)
        self.n_slots = int(n_slots)
        self.start, self.stop = int(start), int(stop)
        nbytes = self.n_slots * int(np.prod(self.shape)) * self.dtype.itemsize
        self._shm = None
        self._shared_len = 0
        if shared:
            import pickle
            from multiprocessing import shared_memory

            blob = (pickle.dumps(shared_values, protocol=pickle.HIGHEST_PROTOCOL)
                    if shared_values else b"")
            self._shm = shared_memory.SharedMemory(create=True,
                                                   size=max(nbytes + len(blob), 1))
            buf = self._shm.buf
            if blob:
                buf[nbytes:nbytes + len(blob)] = blob
                self._shared_len = len(blob)
        else:
            buf = bytearray(max(nbytes, 1))
        self._slots = np.ndarray((self.n_slots, *self.shape), dtype=self.dtype, buffer=buf)
        self._shared = dict(shared_values or {})
        self._cond = threading.Condition()
        self._next = self.start  # the next frame the decoder writes
        self._low = self.start  # frames below this are no longer read
        self._error: BaseException | None = None
        self._ended = False
        self._closing = False
        self.decode_s = 0.0  # CPU seconds of the decoder thread (decode, grey, copy into a slot)
        self.wait_s = 0.0  # time the decoder waited for a free slot
        self._thread = threading.Thread(
            target=self._run, args=(source,), name="drumpiv-decoder", daemon=True
        )
        self._thread.start()

    # -- decoder thread -------------------------------------------------------------------
    def _run(self, source) -> None:
        try:
            it = source.iter_range(self.start, self.stop)
            while True:
                with self._cond:
                    while self._next - self._low >= self.n_slots and not self._closing:
                        t0 = time.perf_counter()
                        self._cond.wait()
                        self.wait_s += time.perf_counter() - t0
                    if self._closing:
                        return
                t0 = time.thread_time()  # the decoder's CPU (its wall time waits on the cores)
                item = next(it, None)
                if item is None:
                    break
                idx, frame = item
                self._slots[idx % self.n_slots] = frame
                self.decode_s += time.thread_time() - t0
                with self._cond:
                    self._next = idx + 1
                    self._cond.notify_all()
        except BaseException as exc:  # raised to the reader of the frame that is missing
            with self._cond:
                self._error = exc
        finally:
            with self._cond:
                self._ended = True
                self._cond.notify_all()

    # -- readers ----------------------------------------------------------------------------
    @property
    def n_decoded(self) -> int:
        """Frames decoded so far (absolute index of the next one)."""
        return self._next

    def wait_for(self, index: int) -> bool:
        """Block until frame ``index`` is decoded; False when the video ends before it."""
        with self._cond:
            while self._next <= index and not self._ended:
                self._cond.wait()
            if self._next > index:
                return True
            if self._error is not None:
                raise self._error
            return False

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` (a view of its slot; it stays valid until :meth:`release` passes it)."""
        if index < self._low:
            raise IndexError(f"frame {index} was released (lowest kept: {self._low})")
        if not self.wait_for(index):
            raise IndexError(f"frame {index} is beyond the decoded video ({self._next} frames)")
        return self._slots[index % self.n_slots]

    def release(self, below: int) -> None:
        """No chunk reads frames below ``below`` any more: their slots may be reused."""
        with self._cond:
            if below > self._low:
                self._low = below
                self._cond.notify_all()

    def ref(self) -> RingRef:
        """The handle a worker process reads frames through (shared rings only)."""
        if self._shm is None:
            raise ValueError("this ring is not in shared memory")
        return RingRef(self._shm.name, self.shape, self.dtype.str, self.n_slots,
                       self._shared_len)

    def shared(self) -> dict:
        """The pass's shared values (as :meth:`RingRef.shared` gives them in a worker)."""
        return self._shared

    def close(self) -> None:
        """Stop the decoder and free the slots (the shared block is unlinked)."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=10)
        self._slots = None
        if self._shm is not None:
            self._shm.unlink()  # the name goes now; the memory when the last mapping does
            try:
                self._shm.close()
            except BufferError:  # a frame view still held by the caller keeps the mapping
                pass
            self._shm = None

    def __enter__(self) -> FrameRing:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
