"""A toy project used to exercise the framework (tests only)."""
