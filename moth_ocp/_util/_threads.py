"""One instance per thread and key (CasADi Functions keep working memory that threads must not share)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

__all__ = ["per_thread"]

_TLS = threading.local()


def per_thread(factory: Callable[..., Any], *key: Any) -> Any:
    """``factory(*key)``, built once per thread and key.

    A casadi Function's working memory is not shared between threads, so every thread gets its
    own CVODES / Ipopt instance.
    """
    cache = getattr(_TLS, "cache", None)
    if cache is None:
        cache = _TLS.cache = {}
    k = (factory, *key)
    obj = cache.get(k)
    if obj is None:
        obj = cache[k] = factory(*key)
    return obj
