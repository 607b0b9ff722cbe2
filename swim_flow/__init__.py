"""swim_flow."""
