"""The evaluation of driving policies, one module per concept; ``python -m trainer.evaluate``
is its command line.

* :mod:`~trainer.evaluation.runs`: training run directories and the policies built from them;
* :mod:`~trainer.evaluation.results`: per-episode results and their per-policy summaries;
* :mod:`~trainer.evaluation.driving`: seeded episodes driven side by side, the oracle asked;
* :mod:`~trainer.evaluation.setting`: the ``EnvConfig`` an evaluation runs on;
* :mod:`~trainer.evaluation.report`: the table, the CSVs, ``results.md`` and the figures.
"""
