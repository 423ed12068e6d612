"""The answer cache: what a teacher answered, by prompt id, for every process to serve again.

* :mod:`~oracle_service.cache.protocol`: :class:`AnswerStore`, the protocol both stores satisfy,
  and :class:`AnswerRecord`, an answer as stored;
* :mod:`~oracle_service.cache.embedded`: :class:`DiskAnswers`, a diskcache in the cache
  directory;
* :mod:`~oracle_service.cache.redis`: ``SharedAnswers``, one hash in the shared store
  (``ORACLE_STORE``; imported by its module path only);
* :mod:`~oracle_service.cache.front`: :class:`AnswerCache`, the memory front over a store and
  its writer (the ``cache`` link, :mod:`oracle_service.links.cache`, reads through it).
"""

from oracle_service.cache.embedded import DiskAnswers
from oracle_service.cache.front import AnswerCache
from oracle_service.cache.protocol import RECOMPUTABLE_SOURCES, AnswerRecord, AnswerStore

__all__ = ["RECOMPUTABLE_SOURCES", "AnswerCache", "AnswerRecord", "AnswerStore", "DiskAnswers"]
