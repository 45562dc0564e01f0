"""Recording and review: the mission folder (SQLite recorder, video), replay, exports, privacy redaction,
the mission catalogue."""
