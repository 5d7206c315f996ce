"""Demo stages keyed by their settings: OUT/stages.json records, per stage, the settings that made its
outputs and a digest of them chained with the digests of the stages it reads from (as `generate`
hashes its spec).  A stage is reused only when its outputs exist and its digest is unchanged; when
the settings (or an upstream stage) changed, or no record says what made the outputs, the stage
reruns after a message naming what differs, or, with ``rerun=False``, the demo stops with that
message.  Standard library only (imported by the CLI parser's module)."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path

from .._util import write_text_atomic

__all__ = ["StageLedger", "StaleStageError", "settings_digest"]

LEDGER = "stages.json"


class StaleStageError(RuntimeError):
    """Outputs exist from other settings and rerunning was not allowed."""


def settings_digest(settings: dict, upstream: Iterable[str | None] = ()) -> str:  # None: upstream unrecorded
    doc = json.dumps({"settings": settings, "upstream": list(upstream)}, sort_keys=True, default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def _differences(old: dict, new: dict) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [f"{k} {old.get(k, '(unset)')!r} -> {new.get(k, '(unset)')!r}" for k in keys
            if old.get(k) != new.get(k)]


class StageLedger:
    """The record of which settings produced each stage's outputs under ``out``."""

    def __init__(self, out: Path | str, *, rerun: bool = True, log: Callable[[str], None] = print):
        self.out = Path(out)
        self.path = self.out / LEDGER
        self.rerun = rerun
        self.log = log
        self.doc: dict = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.ran: dict[str, bool] = {}  # stage -> True if run now, False if reused
        self.stale: set[str] = set()  # stages whose old outputs were removed to rerun them

    def digest(self, name: str) -> str | None:
        return self.doc.get(name, {}).get("digest")

    def check(self, name: str, settings: dict, outputs: list[Path], upstream: Iterable[str] = ()) -> bool:
        """True if the stage can be reused.  Otherwise remove its stale outputs (or raise
        StaleStageError when rerunning is not allowed) and return False."""
        ups = list(upstream)
        digest = settings_digest(settings, [self.digest(u) for u in ups])
        exists = [p for p in outputs if p.exists()]
        rec = self.doc.get(name)
        if rec and rec.get("digest") == digest and len(exists) == len(outputs):
            return True
        if not exists:
            return False
        if rec is None:
            why = "no record of the settings that made them (no entry in stages.json)"
        else:
            diffs = _differences(rec.get("settings", {}), settings)
            changed_up = [u for u, d in zip(ups, rec.get("upstream", []), strict=False)
                          if d != self.digest(u)]
            if changed_up:
                diffs.append("upstream stage(s) rerun: " + ", ".join(changed_up))
            if len(exists) < len(outputs):
                diffs.append("missing output(s): " + ", ".join(str(p) for p in outputs if not p.exists()))
            why = "; ".join(diffs) or "the stage's record does not match"
        msg = f"[{name}] outputs {', '.join(str(p) for p in exists)} are stale: {why}"
        if not self.rerun:
            raise StaleStageError(f"{msg}.  Rerun without --no-rerun to redo the stage, "
                                  "or use another --out.")
        self.log(f"{msg}; rerunning")
        self.stale.add(name)
        for p in exists:
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()
        return False

    def record(self, name: str, settings: dict, upstream: Iterable[str] = (), *, ran: bool,
               command: str = "") -> None:
        import time

        ups = list(upstream)
        up_digests = [self.digest(u) for u in ups]
        old = self.doc.get(name, {})
        run_at = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()) if ran or "run_at" not in old \
            else old["run_at"]
        self.doc[name] = {"digest": settings_digest(settings, up_digests), "settings": settings,
                          "upstream": up_digests, "upstream_stages": ups, "command": command,
                          "run_at": run_at}
        self.ran[name] = ran
        self.out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path, json.dumps(self.doc, indent=1, default=str))
