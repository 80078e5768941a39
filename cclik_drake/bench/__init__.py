"""The evaluation benchmark in parts (``cclik_drake.benchmark`` runs it): ``common``
(constants, options, discovery, aggregation), ``jobs`` (the worker processes), ``figures``,
``targets`` (grading) and ``report`` (``REPORT.md``)."""
