"""Batch processing: a manifest of jobs, one task per input, resumable, on local processes or a Ray cluster.

``sitepose batch run MANIFEST`` plans the tasks (:mod:`.plan`), skips those whose output is complete and whose
content hash is unchanged (:mod:`.hashing`), runs the others through an engine (:mod:`.engines`) that calls
:func:`.task.run_task`, and appends one line per finished task to ``ROOT/batch.jsonl`` (:mod:`.runner`).
"""
