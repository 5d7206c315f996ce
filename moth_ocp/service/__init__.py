"""The HTTP service: the FastAPI app and its schemas (``_service.py``; needs
``pip install 'moth-ocp[service]'``) and the persistent dataset jobs (``_jobs.py``: SQLite job
store, one job process per dataset, ``python -m moth_ocp.service DIR ID``).

The app's names are loaded on first use, so the job store and the job process do not import
FastAPI.
"""

from ._jobs import Job, JobRunner, JobStore, ServerLock, dataset_path, job_progress

_APP_NAMES = ("CONTROL_LIMITS", "STATE_LIMITS", "TARGET_LIMITS", "ServiceConfig", "create_app", "is_loopback")

__all__ = ["CONTROL_LIMITS", "STATE_LIMITS", "TARGET_LIMITS", "Job", "JobRunner", "JobStore", "ServerLock",
           "ServiceConfig", "create_app", "dataset_path", "is_loopback", "job_progress"]


def __getattr__(name: str):
    if name in _APP_NAMES:
        from . import _service

        return getattr(_service, name)
    raise AttributeError(f"module 'moth_ocp.service' has no attribute {name!r}")
