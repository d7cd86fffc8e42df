"""The study's reports: the self-contained HTML page of a merged study dataset."""

from gcrflow.report.study import Report, lab_agreement, load_lab_table, study_report

__all__ = ["Report", "lab_agreement", "load_lab_table", "study_report"]
