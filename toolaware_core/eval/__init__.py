"""Evaluation: scenarios, benchmark runners and reports."""
