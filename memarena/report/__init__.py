"""Reports: the paper's tables, figures and leaderboard from rows and published data."""
