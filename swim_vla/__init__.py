"""swim_vla."""
