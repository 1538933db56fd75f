"""How we know: evaluation runs, their metrics, reports, charts and pictures (analyses of the
runs are `hybridnav.analysis`)."""
