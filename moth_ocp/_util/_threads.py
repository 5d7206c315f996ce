"""One instance per thread and key (CasADi Functions keep working memory that threads must not share)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

__all__ = ["per_thread"]

_TLS = threading.local()
# Building CasADi objects (symbols, Functions, integrator and nlpsol plugins) touches CasADi's global
# state and is not thread-safe: two threads constructing CVODES integrators at once crashed the
# process (a segfault inside casadi.integrator, seen in a test run).  Builds are serialised; calls
# into the built objects still run in parallel (casadi releases the GIL while solving).
_BUILD_LOCK = threading.RLock()


def per_thread(factory: Callable[..., Any], *key: Any) -> Any:
    """``factory(*key)``, built once per thread and key.

    A casadi Function's working memory is not shared between threads, so every thread gets its
    own CVODES / Ipopt instance; the builds themselves run one at a time (``_BUILD_LOCK``).
    """
    cache = getattr(_TLS, "cache", None)
    if cache is None:
        cache = _TLS.cache = {}
    k = (factory, *key)
    obj = cache.get(k)
    if obj is None:
        with _BUILD_LOCK:
            obj = cache[k] = factory(*key)
    return obj
