"""What a run reports: typed summaries of trial records, the markdown writers and the figures."""
