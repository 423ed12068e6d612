"""Links of the answer chain.

Each link either answers a :class:`~oracle_service.links.base.Query` or passes (returns
``None``); :mod:`oracle_service.domain.chain` walks them in order. ``cache`` answers what it has
seen, ``surrogate`` answers when confident, the LLM links (``claude``, ``openai``) answer while the
budget allows, and ``heuristic`` always answers.
"""
