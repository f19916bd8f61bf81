"""Robustness studies at scale: a spec's axes as runs, run as dask tasks in chunks, rows to Parquet.

``spec`` reads a study, ``plan`` turns a run index into its experiment, ``chunks`` is a task,
``engine`` runs tasks (embedded or on a cluster), ``results`` reads and summarises them,
``figures`` draws them.  ``sweep`` and ``tune`` run on the same engine.  Only ``engine`` imports dask,
and only ``chunks``/``results`` pyarrow (the 'study' extra); the core imports none of this.
"""
