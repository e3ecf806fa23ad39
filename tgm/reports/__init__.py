"""The paper's tables and figures, compiled from MLflow alone (naming contract: ``reports/tables.py``)."""

from tgm.reports.compile import compile_report, write_study
from tgm.reports.study import Study, load_study

__all__ = ["compile_report", "write_study", "Study", "load_study"]
