"""Evaluation: poses against ground truth, for known objects (``semkp evaluate``, BOP datasets,
the paper's Table I) and for classes (``semkp evaluate-classes``, renders of held-out CAD models,
its Table II).

One shape for both:

- :mod:`~semkp_rs.evaluation.records`: what inference yields — a :class:`PoseRecord` per target
  and fit variant, with its errors;
- :mod:`~semkp_rs.evaluation.evaluators`: pure functions from records (or detections) to the
  rows of a summary — Table I rows, Table II rows, the detector's AP, error curves;
- :mod:`~semkp_rs.evaluation.report`: the one writer of a run's folder (md / json / csv / png,
  every file atomic, an earlier run of the same kind cleared, nothing else touched);
- :mod:`~semkp_rs.evaluation.instances` and :mod:`~semkp_rs.evaluation.classes`: the two runs.
"""

from semkp_rs.evaluation.classes import (
    PAPER_TABLE2,
    KeypointCorruption,
    evaluate_classes,
    format_table,
    held_out_class_models,
    viewpoint_truth,
)
from semkp_rs.evaluation.evaluators import detection_scores, error_curves, metric_row, tables, viewpoint_row
from semkp_rs.evaluation.instances import (
    VARIANTS,
    check_summary,
    evaluate,
    read_summary,
    spread,
    write_summary,
)
from semkp_rs.evaluation.records import FAILED_DEG, PoseRecord, metric_record, viewpoint_record
from semkp_rs.evaluation.report import Report, ReportLayout

__all__ = [
    "FAILED_DEG",
    "PAPER_TABLE2",
    "VARIANTS",
    "KeypointCorruption",
    "PoseRecord",
    "Report",
    "ReportLayout",
    "check_summary",
    "detection_scores",
    "error_curves",
    "evaluate",
    "evaluate_classes",
    "format_table",
    "held_out_class_models",
    "metric_record",
    "metric_row",
    "read_summary",
    "spread",
    "tables",
    "viewpoint_record",
    "viewpoint_row",
    "viewpoint_truth",
    "write_summary",
]
