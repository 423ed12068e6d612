"""``/label`` jobs: persisted, resumable dataset labeling, run beside the hot routes.

* :mod:`~oracle_service.jobs.protocol`: :class:`JobStore` and :class:`Schedule`, the protocols
  the runner uses, and the job's values (:class:`JobStatus`, ...);
* :mod:`~oracle_service.jobs.embedded`: :class:`SqliteJobStore`, ``jobs.sqlite3`` in the cache
  directory; :mod:`~oracle_service.jobs.schedule`: :class:`OwnJobs`, its schedule;
* :mod:`~oracle_service.jobs.redis`: ``RedisJobStore``, in the shared store (with the leases);
  :mod:`~oracle_service.jobs.leases`: ``LeasedJobs``, one replica at a time per job (both
  imported by their module paths only);
* :mod:`~oracle_service.jobs.runner`: :class:`JobRunner`, which runs a store's jobs as its
  schedule says; :mod:`~oracle_service.jobs.worker`: the worker process that answers a job's
  pages when its links need only the CPU (the cache and the heuristic).
"""

from oracle_service.jobs.embedded import SqliteJobStore
from oracle_service.jobs.protocol import JobStatus, JobStore, Schedule
from oracle_service.jobs.runner import JobRunner, Pacer, dump_results
from oracle_service.jobs.schedule import OwnJobs

__all__ = [
    "JobRunner",
    "JobStatus",
    "JobStore",
    "OwnJobs",
    "Pacer",
    "Schedule",
    "SqliteJobStore",
    "dump_results",
]
