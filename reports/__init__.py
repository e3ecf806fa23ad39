"""The paper's tables and figures, compiled from MLflow alone (the names they read: ``tgm.track.contract``)."""

from tgm_reports.compile import compile_report, write_study
from tgm_reports.study import Study, load_study

__all__ = ["compile_report", "write_study", "Study", "load_study"]
