"""Analysis and validation: joint angles, agreement with a reference system, reports."""
