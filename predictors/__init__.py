"""Motion predictors (torch lives here)."""
