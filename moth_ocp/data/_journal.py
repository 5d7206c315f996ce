"""The journal of a dataset job: ``FILE.h5.parts/`` with a manifest of the job's settings and one
atomically written part file per finished work chunk, under an exclusive lock.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np

from .._util import FileLock, atomic_write

__all__ = ["_manifest_hash", "_part_path", "_write_part", "_read_part", "_Lock", "_diff"]


# ---------------------------------------------------------------------------------------------
# the journal
# ---------------------------------------------------------------------------------------------


def _manifest_hash(manifest: dict) -> np.ndarray:
    blob = json.dumps(manifest, sort_keys=True).encode()
    return np.frombuffer(hashlib.sha256(blob).digest(), dtype=np.uint8).copy()


def _part_path(journal: str, index: int) -> str:
    return os.path.join(journal, f"part-{index:08d}.npz")


def _write_part(journal: str, index: int, rows: tuple[int, int], xf, status, digest, mhash) -> None:
    def write(fh):
        np.savez(fh, rows=np.array(rows, dtype=np.int64), xf=xf, status=status, digest=digest,
                 manifest=mhash)

    atomic_write(_part_path(journal, index), write)


def _read_part(journal: str, index: int, rows: tuple[int, int], mhash: np.ndarray) -> dict:
    """Load and check one journal part; ValueError naming the file if it is not the expected part."""
    p = _part_path(journal, index)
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
