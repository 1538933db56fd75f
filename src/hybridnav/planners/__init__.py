"""Who decides: planners behind one protocol (`hybridnav.planners.base.Planner`)."""
