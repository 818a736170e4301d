"""Many videos at once: ``job`` (one video's job record), ``run`` (``hmvfas dms FOLDER``: plan, local workers,
tables, resume), ``cluster`` (the same jobs on a Dask cluster), ``lockstep`` (videos side by side in one worker)
and ``face_batch`` (several frames of one video per network call).

This package imports nothing at import time, so :mod:`dms.pipeline` may use ``face_batch`` without loading the
batch runner."""
