"""Controllers: the analytic model and one small pure module per method (SPEC §4)."""
