"""classical package."""
