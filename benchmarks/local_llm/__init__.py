"""The local model (SmolLM2-135M behind llama-cpp-python's server) as a teacher: its answers
on fixed state sets and its driving, beside the heuristic and the prompt-reading fakes
(``python -m benchmarks.local_llm``; the prompt variants compared:
``python -m benchmarks.prompt_variants``)."""
