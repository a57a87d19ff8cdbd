"""The figures multicup reports: the network's (:mod:`multicup.evaluation.network`), the paper's Table 1
(:mod:`~multicup.evaluation.table1`, :mod:`~multicup.evaluation.metrics`, :mod:`~multicup.evaluation.report`),
the object counts (:mod:`~multicup.evaluation.object_counts`, :mod:`~multicup.evaluation.object_counts_report`) and
the real labelled frames (:mod:`~multicup.evaluation.frames`, :mod:`~multicup.evaluation.frames_report`)."""
