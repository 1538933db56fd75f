"""How we know: metrics, evaluation runs, reports and pictures."""
