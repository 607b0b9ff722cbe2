"""spirob."""
