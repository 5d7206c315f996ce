"""Building blocks shared by the subpackages (no model or numerics knowledge here).

Validation helpers (errors name the field, row and column), the C build with its disk cache
(used by the Rodas4 kernel and the sparse network kernels), atomic files and file locks, the
watch-parent thread of worker processes, and the per-thread cache of CasADi instances.
Semi-public: for moth_ocp's own subpackages and tests; not part of the user API.
"""

from ._cbuild import (
    build_extension,
    build_shared_library,
    cache_dir,
    cache_info,
    clear_cache,
    library_by_recipe,
    prune_cache,
)
from ._files import (
    FileLock,
    atomic_write,
    check_free_space,
    check_output_path,
    check_owned,
    commit_file,
    committed_temp,
    disk_full_message,
    fsync_dir,
    make_temp,
    remove_quietly,
    write_text_atomic,
)
from ._interrupt import Interrupt, interruptible
from ._lazy import lazy_getattr
from ._process import spawn_context, watch_parent
from ._progress import Progress, progress_bar
from ._threads import per_thread
from ._validate import (
    as_batch,
    as_rectangular,
    check_batch,
    check_finite,
    check_positive,
    check_range,
    check_vector,
    first_bad,
    int_field,
)

__all__ = ["FileLock", "Interrupt", "as_batch", "as_rectangular", "atomic_write", "build_extension",
           "build_shared_library", "cache_dir", "cache_info", "clear_cache", "prune_cache", "check_batch",
           "check_finite", "check_positive",
           "check_range", "check_vector", "check_free_space", "check_output_path", "check_owned",
           "commit_file", "committed_temp", "disk_full_message", "first_bad", "fsync_dir", "int_field",
           "interruptible", "lazy_getattr", "library_by_recipe", "make_temp",
           "per_thread", "Progress", "progress_bar", "remove_quietly", "spawn_context", "watch_parent",
           "write_text_atomic"]
