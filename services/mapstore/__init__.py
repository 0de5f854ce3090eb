"""The mapping store: each camera's image ↔ ground table, learned from the robot, kept durably in SQLite."""
