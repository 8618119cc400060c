"""Comparison reports of a results folder: Markdown, self-contained HTML and PDF."""

from aoibench.report.build import make_report

__all__ = ["make_report"]
