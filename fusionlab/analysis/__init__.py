"""Sweep directories in, documents out.

``sweep`` reads a sweep (one row per job record, overrides by Hydra's own parser), ``labels``
says what the reports show about a step, a variant or a corruption (from the records' configs),
``table`` pools the cells and their statistics, ``render`` and ``plot`` draw a table, ``report``
writes a sweep's grid files, ``claims`` judges the checks and the paper's claims, ``document``
writes docs/results.md, ``callback`` runs ``report`` when a Hydra multirun ends.
"""
