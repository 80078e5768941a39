"""Batch retargeting of a motion library (``cclik-drake batch``), locally or on Ray.

* :mod:`~cclik_drake.batch.discovery`: INPUT files, folders and globs -> clips;
* :mod:`~cclik_drake.batch.manifest`: ``manifest.json`` (resume) and ``summary.md``;
* :mod:`~cclik_drake.batch.worker`: one clip in a worker (never raises);
* :mod:`~cclik_drake.batch.pool`: the local process pool;
* :mod:`~cclik_drake.batch.ray_backend`: one Ray task per clip;
* :mod:`~cclik_drake.batch.exports`: ``csv`` and ``motion-npz``;
* :mod:`~cclik_drake.batch.runner`: the driver (:func:`run_batch`);
* :mod:`~cclik_drake.batch.throughput`: the scaling benchmark.
"""
