"""The least-squares fit, its statistics and the observability analysis: what every problem is solved by."""
