"""Hand-over of finished chunks to the writer process of ``generate`` through shared memory.

The streaming writer of ``generate`` (``_generate._stream``) used to receive each chunk's arrays
pickled through a pipe: four copies and some forty wake-ups per chunk of 16 384 rows (2.5 MB), about
0.3-0.5 CPU seconds per million rows on a two-core machine, where every such second is taken from
the integrator (issue 12).  Here the arrays go into one of a few fixed slots of a shared mapping;
the pipe carries only the slot's number, and the writer writes the rows to the file straight from
the slot and sends it back free once they are written.  A forked writer inherits an anonymous
mapping; a spawned one (when JAX or torch threads run in the parent, as in a notebook) maps the
same file, ``ring.tmp`` in the job's journal directory (preallocated, so a full disk is an error
here and never a SIGBUS later; removed at the end, and by the next run after a kill, with the
journal's other temp files).

Where ``generate`` integrates in threads (the fast method), each chunk is sampled and integrated in
its own slot, so nothing is copied at the hand-over either: one slot per chunk in flight and two
for the writer.  Memory: ``slots x rows x 153`` bytes (15 MB for the six slots of two workers at the
default chunk size, 7.5 MB for the three of the copying hand-over); a job whose slots would pass
``RING_MAX_BYTES`` (chunks of more than ~290 000 rows on two workers) copies, or uses the pipe.
"""

from __future__ import annotations

import mmap
import os

import numpy as np

__all__ = ["ChunkRing", "RING_SLOTS", "RING_MAX_BYTES", "ring_fits"]

RING_SLOTS = 3  # one being filled, one being copied out by the writer, one spare
RING_MAX_BYTES = 256 * 2**20  # larger work chunks go through the pipe (memory stays bounded)
# per row: x0 (8 float64), u (3 float64), xf (8 float64), status (1 int8)
_FIELDS = (("x0", (8,), np.float64), ("u", (3,), np.float64), ("xf", (8,), np.float64),
           ("status", (), np.int8))
_PER_ROW = [int(np.prod(shape, dtype=np.int64)) for _, shape, _ in _FIELDS]  # elements per row
ROW_BYTES = sum(k * np.dtype(dt).itemsize for k, (_, _, dt) in zip(_PER_ROW, _FIELDS, strict=True))


def ring_fits(rows: int, slots: int = RING_SLOTS) -> bool:
    """Whether a ring of ``slots`` slots of ``rows`` rows stays within ``RING_MAX_BYTES``."""
    return int(rows) * ROW_BYTES * int(slots) <= RING_MAX_BYTES


class ChunkRing:
    """``slots`` slots of up to ``rows`` rows of (x0 (rows, 8), u (rows, 3), xf (rows, 8) float64,
    status (rows,) int8) in one shared mapping: anonymous (``path`` None: create it before forking)
    or of the file ``path`` (created here; a pickled ring, as a spawned process receives it, maps
    the same file).  :meth:`put` in one process, :meth:`view` in the other (the slot's ownership
    is passed by message: this class does no locking).  OSError (ENOSPC) when the file's space
    cannot be allocated."""

    def __init__(self, rows: int, slots: int = RING_SLOTS, path: str | None = None,
                 _create: bool = True) -> None:
        if int(rows) < 1 or int(slots) < 1:
            raise ValueError(f"ChunkRing: rows and slots must be >= 1, got {rows} and {slots}")
        self.rows, self.slots, self.path = int(rows), int(slots), path
        # each field starts on a 64-byte boundary
        self._offsets, off = [], 0
        for k, (_, _, dt) in zip(_PER_ROW, _FIELDS, strict=True):
            self._offsets.append(off)
            off += -(-self.rows * k * np.dtype(dt).itemsize // 64) * 64
        self.slot_bytes = off
        size = self.slots * self.slot_bytes
        if path is None:
            self._mm = mmap.mmap(-1, size)  # Unix: MAP_SHARED | MAP_ANONYMOUS
            return
        flags = os.O_RDWR | getattr(os, "O_NOFOLLOW", 0) | ((os.O_CREAT | os.O_TRUNC) if _create else 0)
        fd = os.open(path, flags, 0o600)
        try:
            if _create and hasattr(os, "posix_fallocate"):
                os.posix_fallocate(fd, 0, size)
            elif _create:  # no posix_fallocate (macOS): the blocks written out, zeros
                zeros = bytes(min(size, 2**20))
                for off in range(0, size, len(zeros)):
                    os.write(fd, zeros[: min(len(zeros), size - off)])
            self._mm = mmap.mmap(fd, size)  # MAP_SHARED
        finally:
            os.close(fd)

    def __reduce__(self):
        if self.path is None:
            raise TypeError("an anonymous ChunkRing is shared by fork only; give it a path to send it "
                            "to a spawned process")
        return (ChunkRing, (self.rows, self.slots, self.path, False))

    def _views(self, slot: int, n: int) -> list[np.ndarray]:
        if not 0 <= slot < self.slots or not 0 <= n <= self.rows:
            raise ValueError(f"ChunkRing: slot {slot} of {self.slots}, {n} rows of at most {self.rows}")
        base = slot * self.slot_bytes
        return [np.frombuffer(self._mm, dtype=dt, count=n * k, offset=base + off).reshape((n, *shape))
                for (_, shape, dt), k, off in zip(_FIELDS, _PER_ROW, self._offsets, strict=True)]

    def put(self, slot: int, x0: np.ndarray, u: np.ndarray, xf: np.ndarray, status: np.ndarray) -> int:
        """Copy one chunk's arrays into ``slot``; returns its number of rows."""
        n = len(x0)
        for view, a, (name, shape, _) in zip(self._views(slot, n), (x0, u, xf, status), _FIELDS, strict=True):
            if np.shape(a) != (n, *shape):
                raise ValueError(f"ChunkRing.put: {name} has shape {np.shape(a)}, expected {(n, *shape)}")
            view[...] = a
        return n

    def view(self, slot: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The ``n`` rows in ``slot`` (x0, u, xf, status) in place, without a copy: valid only until
        the slot is handed back (the writer hands it back once the rows are in the file)."""
        x0, u, xf, st = self._views(slot, n)
        return x0, u, xf, st

    def close(self, remove: bool = False) -> None:
        """Unmap; ``remove``: also delete the ring's file (the creating process, at the end).
        While arrays of :meth:`view` are still alive (a job stopped by an exception keeps its
        chunks in the traceback) the mapping is left to be freed with the last of them."""
        try:
            self._mm.close()
        except BufferError:
            pass
        if remove and self.path is not None:
            try:
                os.remove(self.path)
            except FileNotFoundError:
                pass
