"""population_store package."""
