"""Fault campaigns: sweep a base scenario over many cases, simulate them in batches, tabulate.

Modules: ``spec`` (the campaign file), ``runner`` (chunks, engines, resume), ``results``
(the table), ``plots`` (matplotlib, optional). The batch simulation itself is
:mod:`mixers.batch`.
"""
