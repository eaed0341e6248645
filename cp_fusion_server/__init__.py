"""cp_fusion_server package."""
