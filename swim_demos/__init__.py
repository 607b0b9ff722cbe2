"""swim_demos."""
