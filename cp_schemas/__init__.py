"""cp_schemas package."""
