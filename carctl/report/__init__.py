"""Offline HTML reports of telemetry runs (the seed's LaTeX reports, appendices L–T)."""

from carctl.report.html import generate_report
from carctl.report.runs import Run, RunSummary, read_run, summarize

__all__ = ["Run", "RunSummary", "generate_report", "read_run", "summarize"]
