"""cp_agent package."""
