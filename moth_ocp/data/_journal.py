"""The journal of a dataset job: ``FILE.h5.parts/`` with a manifest of the job's settings and one
atomically written part file per finished work chunk, under an exclusive lock.

A part (``part-NNNNNNNN.bin``, chunk NNNNNNNN) is a fixed little-endian header followed by the
chunk's rows::

    magic      16 bytes   b"moth_ocp-part-1\\n"
    rows       2 x int64  first row, one past the last row (n = rows[1] - rows[0])
    crc32      uint32     zlib.crc32 of everything after the header (xf, then status); 4 bytes pad
    manifest   32 bytes   sha256 of the job's manifest (a part of another job is never used)
    digest     32 bytes   sha256 of the chunk's sampled inputs (x0, u), checked when resumed
    xf         n x 8 float64 (final states), then status: n x int8

It is written in one pass from the arrays (no container format: ``np.savez``'s zip machinery cost
1.7 ms of CPU per 16 384-row part, this 0.7 ms, issue 12) and read back with its size, header and
checksum checked.  Parts of the earlier format (``part-NNNNNNNN.npz``, the same fields in an npz) are
still read, so a job interrupted under an older version resumes.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib

import numpy as np

from .._util import FileLock, atomic_write

__all__ = ["_manifest_hash", "_part_path", "_part_index", "_write_part", "_read_part", "_Lock", "_diff",
           "finished_chunks"]

_MAGIC = b"moth_ocp-part-1\n"
_HEADER = struct.Struct("<16sqqI4x32s32s")  # magic, rows[0], rows[1], crc32, pad, manifest, digest
_XF_DTYPE = np.dtype("<f8")


# ---------------------------------------------------------------------------------------------
# the journal
# ---------------------------------------------------------------------------------------------


def _manifest_hash(manifest: dict) -> np.ndarray:
    blob = json.dumps(manifest, sort_keys=True).encode()
    return np.frombuffer(hashlib.sha256(blob).digest(), dtype=np.uint8).copy()


def _part_path(journal: str, index: int) -> str:
    return os.path.join(journal, f"part-{index:08d}.bin")


def _legacy_path(journal: str, index: int) -> str:
    return os.path.join(journal, f"part-{index:08d}.npz")


def _part_index(name: str) -> int | None:
    """The chunk index of a part's file name (either format), None for any other name."""
    if not (name.startswith("part-") and name.endswith((".bin", ".npz")) and len(name) == 17):
        return None
    digits = name[5:13]
    return int(digits) if digits.isdigit() else None


def finished_chunks(journal: str, nchunks: int) -> set[int]:
    """Indices below ``nchunks`` of the chunks whose part is in the journal directory ``journal``
    (by name only, either format; an absent directory has none): a job's progress for observers
    such as the service.  A resumed job checks each part before it trusts it."""
    try:
        names = os.listdir(journal)
    except OSError:
        return set()
    return {i for i in map(_part_index, names) if i is not None and i < nchunks}


def _write_part(journal: str, index: int, rows: tuple[int, int], xf, status, digest, mhash) -> None:
    """Write chunk ``index``'s part atomically: xf (n, 8) float64, status (n,) int8, digest (32,)
    and mhash (32,) uint8, rows (first, one past last)."""
    n = rows[1] - rows[0]
    xf = np.ascontiguousarray(xf, dtype=_XF_DTYPE)
    status = np.ascontiguousarray(status, dtype=np.int8)
    if xf.shape != (n, 8) or status.shape != (n,):
        raise ValueError(f"journal part {index}: xf {xf.shape}, status {status.shape} for {n} rows")
    mh, dg = bytes(np.asarray(mhash, dtype=np.uint8)), bytes(np.asarray(digest, dtype=np.uint8))
    if len(mh) != 32 or len(dg) != 32:
        raise ValueError(f"journal part {index}: manifest hash and digest must be 32 bytes, got "
                         f"{len(mh)} and {len(dg)}")
    crc = zlib.crc32(status.data, zlib.crc32(xf.data))
    header = _HEADER.pack(_MAGIC, rows[0], rows[1], crc, mh, dg)

    def write(fh):
        fh.write(header)
        fh.write(xf.data)
        fh.write(status.data)

    atomic_write(_part_path(journal, index), write)


def _read_part(journal: str, index: int, rows: tuple[int, int], mhash: np.ndarray) -> dict:
    """Load and check one journal part (``rows``, ``xf``, ``status``, ``digest``, ``manifest``);
    ValueError naming the file if it is unreadable or not the expected part."""
    p = _part_path(journal, index)
    if not os.path.exists(p) and os.path.exists(_legacy_path(journal, index)):
        return _read_legacy(_legacy_path(journal, index), rows, mhash)
    n = rows[1] - rows[0]
    try:
        with open(p, "rb") as fh:
            blob = fh.read()
    except OSError as e:
        raise ValueError(f"journal part {p} is unreadable ({e})") from None
    size = _HEADER.size + n * (8 * _XF_DTYPE.itemsize + 1)
    if len(blob) < _HEADER.size or blob[:16] != _MAGIC:
        raise ValueError(f"journal part {p} is not a part file of this version")
    _, r0, r1, crc, manifest, digest = _HEADER.unpack_from(blob)
    if [r0, r1] != list(rows) or manifest != bytes(np.asarray(mhash, dtype=np.uint8)):
        raise ValueError(f"journal part {p} does not belong to this job (rows {[r0, r1]}, "
                         f"expected {list(rows)})")
    if len(blob) != size:
        raise ValueError(f"journal part {p} has {len(blob)} bytes, expected {size} (truncated?)")
    body = memoryview(blob)[_HEADER.size:]
    if zlib.crc32(body) != crc:
        raise ValueError(f"journal part {p} is damaged (checksum mismatch)")
    xf = np.frombuffer(blob, dtype=_XF_DTYPE, count=8 * n, offset=_HEADER.size).reshape(n, 8)
    status = np.frombuffer(blob, dtype=np.int8, count=n, offset=_HEADER.size + xf.nbytes)
    return {"rows": np.array([r0, r1], dtype=np.int64), "xf": xf, "status": status,
            "digest": np.frombuffer(digest, dtype=np.uint8),
            "manifest": np.frombuffer(manifest, dtype=np.uint8)}


def _read_legacy(p: str, rows: tuple[int, int], mhash: np.ndarray) -> dict:
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in ("rows", "xf", "status", "digest", "manifest")}
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise ValueError(f"journal part {p} is unreadable ({e})") from None
    n = rows[1] - rows[0]
    if (d["rows"].tolist() != list(rows) or not np.array_equal(d["manifest"], mhash)
            or d["xf"].shape != (n, 8) or d["xf"].dtype != np.float64 or d["status"].shape != (n,)
            or d["status"].dtype != np.int8 or d["digest"].shape != (32,)):
        raise ValueError(f"journal part {p} does not belong to this job (rows {d['rows'].tolist()}, "
                         f"expected {list(rows)})")
    return d


def _Lock(journal: str) -> FileLock:
    """An exclusive, non-blocking flock on the journal directory (released by the OS on SIGKILL)."""
    return FileLock(journal, f"another 'moth-ocp generate' is writing {journal} right now", create=False)


def _diff(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [f"{k}: journal {a.get(k)!r} vs now {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]
