"""What the oracle knows about driving, apart from how it is served or stored.

The scene analysis (:mod:`~oracle_service.domain.scene`), the prompts built from it
(:mod:`~oracle_service.domain.prompts`), the parsing of an LLM's answer
(:mod:`~oracle_service.domain.parsing`), the rule-based driver
(:mod:`~oracle_service.domain.heuristic`), the surrogate's features
(:mod:`~oracle_service.domain.features`) and the chain that walks the links
(:mod:`~oracle_service.domain.chain`).
"""
