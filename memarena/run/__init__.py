"""Running a suite: configuration, planning, the episode loop, backends, rows."""
