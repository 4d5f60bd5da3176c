"""Sinks of an analysis: report JSON, CSVs, the summary picture, terminal tables and
progress, and atomic file writing. They consume results; they compute nothing new."""
