"""Sweep directories or the record store in, documents out.

``sweep`` reads a sweep (one row per job record, overrides by Hydra's own parser), ``store``
keeps finished sweeps as data (job records, bootstrap draws, a sweep index) and reads them back
as the same rows, ``study`` names which stored sweeps play which role, ``labels``
says what the reports show about a step, a variant or a corruption (from the records' configs),
``table`` pools the cells and their statistics, ``render`` and ``plot`` draw a table, ``report``
writes a sweep's grid files, ``claims`` judges the checks and the paper's claims, ``document``
writes docs/results.md and docs/provenance.md, ``callback`` runs ``report`` when a Hydra
multirun ends.
"""
