"""The asynchronous teacher: observations the LLM is asked about in the background.

* :mod:`~oracle_service.teacher.protocol`: :class:`TeacherQueue`, the protocol both queues
  satisfy, the :data:`Outcome` of an offer and the :class:`QueueView` of ``GET /budget``;
* :mod:`~oracle_service.teacher.order`: which waiting prompt is asked next and which one a full
  queue gives up (pure: no I/O, no clock);
* :mod:`~oracle_service.teacher.asking`: what both queues do once an item is taken;
* :mod:`~oracle_service.teacher.embedded`: :class:`LocalTeacherQueue`, in this process's memory;
* :mod:`~oracle_service.teacher.redis`: ``SharedTeacherQueue``, one queue in the shared store for
  every replica (``ORACLE_STORE``; imported by its module path only);
* :mod:`~oracle_service.teacher.redis_scripts`: the Lua scripts that queue (``OFFER``), take
  (``POP``) and count (``STATS``) in that shared queue, each atomic in Redis.
"""

from oracle_service.teacher.embedded import LocalTeacherQueue
from oracle_service.teacher.protocol import OUTCOMES, Outcome, QueueView, Store, TeacherQueue

__all__ = ["OUTCOMES", "LocalTeacherQueue", "Outcome", "QueueView", "Store", "TeacherQueue"]
