"""The Meta-World experiment runner behind ``scripts/run_metaworld_experiments.py``: quick-start variants x seeds,
unattended and restartable (:mod:`.runner`), the variants it knows by name (:mod:`.named_variants`) and its results
table (:mod:`.table`). A research tool over the library, so it lives beside the command lines, not in ``prismatic/``;
it starts each quick start through its module entry point, ``python -m prismatic.eval.metaworld.quickstart``.
"""
